"""Sphinx directives of the embolus site, built from the code so that they cannot go stale.

``.. scenario-table::`` is the table of every :class:`embolus.Scenario` field: its type, its
default (the paper's), its unit and allowed range (:data:`embolus.validation.RANGES`) and its
meaning (the field's entry in the class's numpydoc Parameters section).
"""

import dataclasses
import inspect

from docutils import nodes
from numpydoc.docscrape import NumpyDocString
from sphinx.util.docutils import SphinxDirective


def _default(f: dataclasses.Field) -> str:
    value = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return f"``{value!r}``"


def _range(r) -> str:
    if r is None:
        return ""
    low = f"above {r.low:g}" if r.strict else f"{r.low:g}"
    return f"{low} to {r.high:g}"


def scenario_rows() -> list[tuple[str, ...]]:
    """One row per Scenario field: name, type, default, unit, range, meaning."""
    from embolus.scenario import Scenario
    from embolus.validation import RANGES

    params = {p.name: p for p in NumpyDocString(inspect.getdoc(Scenario))["Parameters"]}
    rows = []
    for f in dataclasses.fields(Scenario):
        if f.name not in params:
            raise ValueError(f"Scenario field {f.name!r} has no entry in the Scenario docstring's Parameters section")
        p = params[f.name]
        r = RANGES.get(f.name)
        rows.append((f"``{f.name}``", p.type, _default(f), r.unit if r else "", _range(r), " ".join(p.desc)))
    return rows


class ScenarioTable(SphinxDirective):
    """The table of every Scenario field."""

    has_content = False
    header = ("field", "type", "default", "unit", "allowed", "meaning")
    widths = (12, 10, 10, 8, 12, 48)

    def _row(self, cells) -> nodes.row:
        row = nodes.row()
        for cell in cells:
            entry = nodes.entry()
            children, messages = self.state.inline_text(cell, self.lineno)
            entry += nodes.paragraph("", "", *children)
            entry += messages
            row += entry
        return row

    def run(self):
        table = nodes.table(classes=["scenario-table"])
        group = nodes.tgroup(cols=len(self.header))
        table += group
        group.extend(nodes.colspec(colwidth=w) for w in self.widths)
        head = nodes.thead()
        head += self._row(self.header)
        body = nodes.tbody()
        body.extend(self._row(r) for r in scenario_rows())
        group += head
        group += body
        return [table]


def setup(app):
    app.add_directive("scenario-table", ScenarioTable)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
