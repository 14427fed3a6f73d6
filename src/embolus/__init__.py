"""embolus: gas bubbles and rigid emboli in the cerebral arterial tree (Hague, Banahan & Chung 2013).

The names below are imported on first use (PEP 562), so that ``import embolus`` and
``embolus --help`` do not load Numba, xarray and matplotlib.
"""

from ._version import __version__ as __version__

#: public name: the module that defines it
_EXPORTS = {
    "Scenario": "scenario",
    "Simulation": "simulation",
    "simulate": "simulation",
    "Tree": "tree",
    "symmetric_tree": "tree",
    "read_tree": "treefile",
    "write_tree": "treefile",
    "RunResult": "results",
    "EnsembleResult": "results",
    "SweepResult": "results",
    "FigureResult": "results",
    "SensitivityResult": "results",
    "open_result": "results",
    "run_ensemble": "ensemble",
    "run_sweep": "sweep",
    "run_sensitivity": "sensitivity",
    "Monitor": "monitor",
    "Journal": "journal",
}

__all__ = sorted([*_EXPORTS, "__version__"])


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'embolus' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
