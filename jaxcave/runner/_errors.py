"""The runner's one error: a scenario file, or an input it names, is wrong.

Every stage of the runner (parse, inputs, simulate, report) raises
:class:`ScenarioError` for what the user can fix, with a one-line message naming
the file, the field and the value.
"""

from __future__ import annotations

__all__ = ["ScenarioError"]


class ScenarioError(ValueError):
    """A scenario file (or an input it names) is wrong.

    The message is one line, ``FILE: field 'F': value V: what is wrong``, the same
    shape as :class:`jaxcave.io.InputError` so the CLI prints either as it is.

    Attributes:
        path: the scenario (or input) file.
        field: the dotted field name (``flow.n``), or None.
        value: the offending value, or None.
        problem: what is wrong and what was expected.
    """

    def __init__(self, path, problem: str, *, field: str | None = None, value=None):
        self.path = str(path)
        self.field = field
        self.value = value
        self.problem = problem
        parts = [self.path]
        if field is not None:
            parts.append(f"field {field!r}")
        if value is not None:
            shown = repr(value)
            parts.append(f"value {shown if len(shown) <= 60 else shown[:57] + '...'}")
        super().__init__(" ".join((": ".join(parts) + ": " + problem).split()))
