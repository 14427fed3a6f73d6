"""Sphinx configuration of the embolus site: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``.

The build is offline (no intersphinx), every warning is an error (``-W``), cross-references are
checked (``nitpicky``) and the tutorials in tutorials/ run as notebooks (myst-nb) on every build.
"""

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
# the checkout's package, for autodoc here and for the notebooks' kernels
sys.path.insert(0, str(SRC))
sys.path.insert(0, str(HERE / "_ext"))
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(SRC), os.environ.get("PYTHONPATH")]))


import embolus  # noqa: E402

project = "embolus"
author = "the embolus developers"
copyright = "2026, the embolus developers"
release = embolus.__version__
version = release

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "numpydoc",
    "embolus_docs",
]

exclude_patterns = ["_build", "figures/data", "**.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}
root_doc = "index"

# every reference within the site must resolve; names of other projects are plain text (no intersphinx)
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|xarray|xr|pandas|pd|matplotlib|dask|distributed|pathlib|os|collections|typing)\..*"),
    (r"py:.*", r"(int|float|str|bool|dict|list|tuple|None|bytes|object|callable|Path|Figure|Dataset|DataArray)"),
]
suppress_warnings = ["myst.header"]

# autodoc + numpydoc: types are written in the docstrings, not repeated from the annotations
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_xref_param_type = False
numpydoc_attributes_as_param_list = False

# MyST and the notebooks: executed at every build (cached in the build folder), any error or
# warning output fails it
myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
nb_execution_mode = "cache"
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_timeout = 600
nb_output_stderr = "warn"
nb_merge_streams = True

html_theme = "pydata_sphinx_theme"
html_title = f"embolus {release}"
html_static_path = ["_static"]
html_css_files = ["embolus.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "header_links_before_dropdown": 4,
    "show_toc_level": 2,
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_sidebars = {"index": []}
html_last_updated_fmt = None
