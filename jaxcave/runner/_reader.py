"""Reading a TOML table field by field: :class:`_Reader`.

Each getter checks one field's type and range and raises a one-line
:class:`ScenarioError` naming the file, the dotted field and the value. The
scenario file and its section tables (``[coupling]``, ``[cave]``,
``[draw_control]``) are all read with it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from ._errors import ScenarioError

__all__ = ["_Reader"]


class _Reader:
    """The tables ``data`` of file ``path``, read one typed field at a time."""

    def __init__(self, path: Path, data: dict):
        self.path, self.data = path, data

    def error(self, field, problem, value=None):
        return ScenarioError(self.path, problem, field=field, value=value)

    def get(self, table, key, default=dataclasses.MISSING):
        t = self.data.get(table, {})
        if key in t:
            return t[key]
        if default is dataclasses.MISSING:
            raise self.error(f"{table}.{key}", "missing (required)")
        return default

    def number(
        self, table, key, default=dataclasses.MISSING, *, lo=None, gt=None, hi=None
    ):
        v = self.get(table, key, default)
        if v is None:
            return None
        f = f"{table}.{key}"
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(f, "expected a number", v)
        if not math.isfinite(v):
            raise self.error(f, "expected a finite number", v)
        if lo is not None and v < lo:
            raise self.error(f, f"expected a number >= {lo}", v)
        if gt is not None and not v > gt:
            raise self.error(f, f"expected a number > {gt}", v)
        if hi is not None and v > hi:
            raise self.error(f, f"expected a number <= {hi:g}", v)
        return float(v)

    def integer(self, table, key, default=dataclasses.MISSING, *, lo=None, hi=None):
        v = self.get(table, key, default)
        f = f"{table}.{key}"
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(f, "expected an integer", v)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.error(f, f"expected an integer in {lo}..{hi or 'inf'}", v)
        return v

    def string(self, table, key, default=dataclasses.MISSING):
        v = self.get(table, key, default)
        if v is not None and (not isinstance(v, str) or not v.strip()):
            raise self.error(f"{table}.{key}", "expected a non-empty string", v)
        return v

    def boolean(self, table, key, default):
        v = self.get(table, key, default)
        if not isinstance(v, bool):
            raise self.error(f"{table}.{key}", "expected true or false", v)
        return v

    def strings(self, table, key, default=dataclasses.MISSING):
        v = self.get(table, key, default)
        if v is None:
            return None
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(
            isinstance(s, str | int) and not isinstance(s, bool) for s in v
        ):
            raise self.error(f"{table}.{key}", "expected a list of names", v)
        return tuple(str(s) for s in v)

    def file(self, table, key, required=True):
        v = self.string(table, key, dataclasses.MISSING if required else None)
        if v is None:
            return None
        return self.resolve(f"{table}.{key}", v)

    def resolve(self, field: str, v: str) -> Path:
        """The file named by ``v`` (relative to this file's folder), which must
        exist: the absolute path."""
        p = Path(v).expanduser()
        p = p if p.is_absolute() else self.path.parent / p
        if not p.is_file():
            what = "a directory, expected a file" if p.is_dir() else "file not found"
            raise self.error(field, f"{what} ({p})", v)
        return p.resolve()
