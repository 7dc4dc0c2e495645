"""The error type and the small CSV layer shared by the mine-format readers.

Every reader goes through :func:`read_csv`, which keeps the 1-based line number of
each data row so that a bad value is reported where the user can find it: the file,
the line, the column and the value, on one line (the CLI prints it and exits 2).
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


class InputError(ValueError):
    """A user input file is malformed.

    The message is one line: ``FILE:LINE: column 'C': value 'V': what is wrong``
    (line, column and value are left out where they do not apply, e.g. a missing
    block has no line). The parts are also kept as attributes.

    Attributes:
        path: the file.
        line: 1-based line number in the file (comment lines counted), or None.
        column: the column name as written in the header, or None.
        value: the offending text or value, or None.
        problem: what is wrong and what was expected.
    """

    def __init__(
        self,
        path: str | Path,
        problem: str,
        *,
        line: int | None = None,
        column: str | None = None,
        value: object = None,
    ):
        self.path = str(path)
        self.line = line
        self.column = column
        self.value = value
        self.problem = problem
        where = self.path if line is None else f"{self.path}:{line}"
        parts = [where]
        if column is not None:
            parts.append(f"column {column!r}")
        if value is not None:
            shown = repr(value) if isinstance(value, str) else str(value)
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            parts.append(f"value {shown}")
        message = ": ".join(parts) + ": " + problem
        super().__init__(" ".join(message.split()))


@dataclasses.dataclass(frozen=True, eq=False)
class Table:
    """A CSV file as header and columns of stripped text cells.

    Attributes:
        path: the file.
        header: the header cells.
        header_line: 1-based line number of the header.
        lines: 1-based line number of each data row.
        delimiter: the field separator found on the header line (None: runs of
            whitespace).
        parsed: the cells, one list per header cell; None: split from ``body``
            on first use (the fast path reads numbers without splitting).
        body: the data lines as read, where ``parsed`` is None.
        numbers: columns already converted to float64 by the fast path.
        text: columns already read as stripped text by the fast path.
    """

    path: str
    header: tuple[str, ...]
    header_line: int
    lines: Sequence[int]
    delimiter: str | None = ","
    parsed: tuple[list[str], ...] | None = None
    body: Sequence[str] = ()
    numbers: Mapping[int, np.ndarray] = dataclasses.field(default_factory=dict)
    text: Mapping[int, list[str]] = dataclasses.field(default_factory=dict)

    @functools.cached_property
    def columns(self) -> tuple[list[str], ...]:
        """The cells, one list per header cell (split on first use)."""
        if self.parsed is not None:
            return self.parsed
        n = len(self.header)
        joined = self.delimiter.join(self.body)
        cells = joined.split(self.delimiter) if self.body else []
        if _SPACE.search(joined) is not None:
            cells = list(map(str.strip, cells))
        return tuple(cells[j::n] for j in range(n))

    @functools.cached_property
    def rows(self) -> tuple[tuple[str, ...], ...]:
        """The data rows (built on first use: the readers work by column)."""
        return tuple(zip(*self.columns, strict=True)) if self.columns else ()

    def error(
        self,
        row: int | None,
        column: int | None,
        problem: str,
        value=None,
        *,
        label: str | None = None,
    ) -> InputError:
        """An :class:`InputError` at data row ``row`` (index; None: the header).

        The column is named by its header cell, or by ``label`` where the header
        cell is not a name (MassFlow's days row).
        """
        line = self.header_line if row is None else self.lines[row]
        name = label if label is not None or column is None else self.header[column]
        return InputError(self.path, problem, line=line, column=name, value=value)

    def cells(self, column: int) -> list[str]:
        if column in self.text:
            return self.text[column]
        return self.columns[column]

    def numeric(self, column: int) -> np.ndarray | None:
        """The column as float64 (NaN and inf kept), or None if a cell is text."""
        if column in self.numbers:
            return self.numbers[column]
        return try_numbers(self.cells(column))


_DELIMITERS = {",": "comma", "\t": "tab", ";": "semicolon"}


def _delimiter(path, line: int, header: str, first_row: str | None) -> str | None:
    """The field separator of a file, from its header line (None: whitespace).

    One of comma, tab and semicolon on the header line is the delimiter. Where the
    header holds several, the one that splits the first data row into as many
    fields as the header wins; a tie is an error. A header with none of them but
    several words separated by spaces is whitespace-delimited.
    """
    present = [d for d in _DELIMITERS if d in header]
    if not present:
        return None if len(header.split()) > 1 else ","
    if len(present) > 1 and first_row is not None:
        fits = [d for d in present if first_row.count(d) == header.count(d)]
        present = fits or present
    if len(present) > 1:
        counts = ", ".join(f"{header.count(d)} {_DELIMITERS[d]}s" for d in present)
        raise InputError(
            path,
            f"ambiguous delimiter: the header line has {counts} and the first data "
            "row does not tell them apart; separate the fields with one of comma, "
            "tab or semicolon only",
            line=line,
        )
    return present[0]


def read_csv(
    path: str | Path, *, what: str, slow: bool = False, decimal: str | None = None
) -> Table:
    """Read a delimited text file: comma, tab, semicolon or whitespace separated.

    The delimiter is found on the header line (see :func:`_delimiter`). Lines
    starting with ``#`` and blank lines are skipped; a UTF-8 byte-order mark
    (Excel) is dropped. ``what`` names the file's role in messages.

    ``decimal``: the decimal separator of the numbers. ``None`` (default): a
    point, and in a semicolon-separated file also a comma (``15046,00``: there
    the comma cannot be a field separator, so the reading is unambiguous);
    ``","``: decimal commas in a semicolon, tab or whitespace separated file (a
    comma-separated file is refused); ``"."``: points only (a decimal comma is
    then reported as ``not a number (a decimal comma? ...)``). A cell is read as
    a decimal-comma number only when the whole cell is one (``-1,5``, ``0,25e3``,
    ``,5``); text cells are left as written. No thousands separators.

    The common file (no quotes, no ``#``, every row complete) is parsed in one C
    pass by ``numpy.loadtxt`` (:func:`_read_fast`); everything else, and
    ``slow=True`` (the reference path), goes through :mod:`csv` line by line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise InputError(path, f"cannot read the {what} file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise InputError(path, f"the {what} file is not UTF-8 text ({e})") from None
    lines = text.splitlines()
    if decimal not in DECIMALS:
        raise ValueError(f"decimal={decimal!r}: expected one of {DECIMALS}")
    if decimal != "." and "," in text:
        lines = _decimal_commas(path, lines, decimal)
    if not slow and "#" not in text:
        table = _read_fast(path, lines)
        if table is not None:
            return table
    numbered = [
        (n, line)
        for n, line in enumerate(lines, start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not numbered:
        raise InputError(path, f"the {what} file is empty (no header line)")
    header_line, first = numbered[0]
    delimiter = _delimiter(
        path, header_line, first, numbered[1][1] if len(numbered) > 1 else None
    )
    if delimiter is None:
        parsed = [tuple(line.split()) for _, line in numbered]
    else:
        reader = csv.reader([line for _, line in numbered], delimiter=delimiter)
        parsed = [tuple(cell.strip() for cell in row) for row in reader]
    header = parsed[0]
    for n, row in zip([n for n, _ in numbered[1:]], parsed[1:], strict=True):
        if len(row) != len(header):
            raise InputError(
                path,
                f"{len(row)} fields, expected {len(header)} as in the header "
                f"(line {header_line}: {', '.join(header)})",
                line=n,
            )
    return Table(
        path=str(path),
        header=header,
        header_line=header_line,
        lines=tuple(n for n, _ in numbered[1:]),
        delimiter=delimiter,
        parsed=tuple(list(c) for c in zip(*parsed[1:], strict=True))
        if len(parsed) > 1
        else tuple([] for _ in header),
    )


DECIMALS = (None, ".", ",")


def _cell_pattern(delimiter: str | None) -> re.Pattern:
    """A whole cell that is a number written with a decimal comma."""
    edge = r"\s" if delimiter is None else re.escape(delimiter) + r"\n"
    number = r"[ \t]*[+-]?(?:\d+,\d*|,\d+)(?:[eE][+-]?\d+)?[ \t]*"
    # only at a cell's start (after a separator or a line start) and up to its end
    return re.compile(rf"(?<![^{edge}]){number}(?![^{edge}])")


def _decimal_commas(path: Path, lines: list[str], decimal: str | None) -> list[str]:
    """The lines with every decimal-comma number cell rewritten with a point.

    ``decimal=None``: only in a semicolon-separated file; ``","``: in any file
    not separated by commas. The header line is left as written.
    """
    h = 0
    while h < len(lines) and (not lines[h].strip() or lines[h].lstrip()[:1] == "#"):
        h += 1
    if h >= len(lines):
        return lines
    nxt = next((x for x in lines[h + 1 :] if x.strip() and x.lstrip()[:1] != "#"), None)
    delimiter = _delimiter(path, h + 1, lines[h], nxt)
    if decimal is None and delimiter != ";":
        return lines  # a comma may separate fields: read as today (points only)
    if delimiter == ",":
        raise InputError(
            path,
            "decimal=',' (decimal commas) cannot be read from a comma-separated "
            "file: separate the fields with semicolons or tabs, or write numbers "
            "with a decimal point",
            line=h + 1,
        )
    body = "\n".join(lines[h + 1 :])
    if "," not in body:
        return lines
    body = _cell_pattern(delimiter).sub(lambda m: m.group(0).replace(",", "."), body)
    return lines[: h + 1] + body.split("\n")


def _read_fast(path: Path, lines: list[str]) -> Table | None:
    """The common case at C speed, or None to take the line-by-line path.

    No comment lines (checked by the caller), no quotes, blank lines only before
    the header, every data row with as many fields as the header: then
    ``numpy.loadtxt`` (or splitting the joined rows once) gives the same cells as
    :mod:`csv`, and the same floats as ``float``. Anything else (including every
    malformed file) returns None, so that the reference path finds the problem
    and reports it exactly as before.
    """
    h = 0
    while h < len(lines) and not lines[h].strip():
        h += 1
    if h == len(lines):
        return None
    body = lines[h + 1 :]
    delimiter = _delimiter(path, h + 1, lines[h], body[0] if body else None)
    if delimiter is None:
        return None
    header = tuple(cell.strip() for cell in lines[h].split(delimiter))
    n = len(header)
    if n < 2 or '"' in lines[h]:
        return None
    if '"' in "".join(body):
        return None
    table = Table(
        path=str(path),
        header=header,
        header_line=h + 1,
        lines=range(h + 2, h + 2 + len(body)),
        delimiter=delimiter,
        body=body,
    )
    if not body:
        return dataclasses.replace(table, parsed=tuple([] for _ in header))
    # One C pass (np.loadtxt) over every column: floats where the first row has a
    # number, strings elsewhere. It also checks that every row has n fields. Any
    # failure (a text cell in a numeric column, a short row, ...) leaves the
    # columns to be split in Python and checked cell by cell.
    first = [cell.strip() for cell in body[0].split(delimiter)]
    if len(first) != n:
        return None
    kinds = [np.float64 if is_number(c) else object for c in first]
    dtype = np.dtype([(f"c{j}", k) for j, k in enumerate(kinds)])
    try:
        rec = np.loadtxt(body, dtype=dtype, delimiter=delimiter, comments=None, ndmin=1)
    except (ValueError, TypeError):
        counts = [line.count(delimiter) for line in body]
        return table if counts.count(n - 1) == len(body) else None
    if rec.shape[0] != len(body):
        return None  # loadtxt skipped blank lines: the reference path reports them
    numbers, text = {}, {}
    for j, k in enumerate(kinds):
        if k is object:
            cells = rec[f"c{j}"].tolist()
            text[j] = (
                list(map(str.strip, cells)) if _SPACE.search("".join(cells)) else cells
            )
        else:
            numbers[j] = np.ascontiguousarray(rec[f"c{j}"])
    return dataclasses.replace(table, numbers=numbers, text=text)


_SPACE = re.compile(r"\s")  # cells to strip (a tab delimiter included)


def find_columns(
    table: Table,
    roles: Mapping[str, Sequence[str]],
    *,
    required: Sequence[str],
    override: Mapping[str, str] | None = None,
) -> dict[str, int]:
    """Map each role to a header index, matching aliases case-insensitively.

    Args:
        table: the file.
        roles: role -> accepted header names (lower case), e.g.
            ``{"easting": ("easting", "x")}``.
        required: the roles that must be present.
        override: role -> exact header name chosen by the user (case-insensitive).

    Returns:
        role -> column index, for the roles found.
    """
    lowered = [h.lower() for h in table.header]
    for j, name in enumerate(lowered):
        if name and name in lowered[:j]:
            raise table.error(None, j, "duplicate column name in the header")
    found: dict[str, int] = {}
    for role, aliases in roles.items():
        if override and role in override:
            want = override[role].lower()
            if want not in lowered:
                raise InputError(
                    table.path,
                    f"no column {override[role]!r} (given for {role}); the header "
                    f"has {', '.join(table.header)}",
                    line=table.header_line,
                )
            found[role] = lowered.index(want)
            continue
        hits = [j for j, name in enumerate(lowered) if name in aliases]
        if len(hits) > 1:
            names = " and ".join(repr(table.header[j]) for j in hits)
            raise table.error(
                None,
                hits[1],
                f"both {names} could be the {role} column; pass "
                f"columns={{{role!r}: ...}} to choose",
            )
        if hits:
            found[role] = hits[0]
    missing = [r for r in required if r not in found]
    if missing:
        expected = "; ".join(f"{r} (one of {', '.join(roles[r])})" for r in missing)
        raise InputError(
            table.path,
            f"missing column(s): {expected}; the header has "
            f"{', '.join(table.header) or 'nothing'}",
            line=table.header_line,
        )
    return found


def parse_number(
    table: Table, row: int, column: int, text: str, *, label: str | None = None
) -> float:
    """One cell as a finite float, or an :class:`InputError` naming it."""
    if text == "":
        raise table.error(
            row, column, "value is missing, expected a number", text, label=label
        )
    try:
        value = float(text)
    except ValueError:
        hint = (
            " (a decimal comma? write numbers with a decimal point)"
            if is_number(text.replace(",", "."))
            else ""
        )
        raise table.error(
            row, column, f"not a number{hint}", text, label=label
        ) from None
    if not math.isfinite(value):
        raise table.error(row, column, "expected a finite number", text, label=label)
    return value


def parse_numbers(table: Table, column: int, *, slow: bool = False) -> np.ndarray:
    """A whole column as finite float64 values (fast path, then the first bad cell).

    ``slow=True`` converts through a NumPy string array (the reference path).
    """
    if slow:
        values = try_numbers(table.cells(column), slow=True)
    else:
        values = table.numeric(column)
    if values is not None and np.all(np.isfinite(values)):
        return values
    for row, text in enumerate(table.cells(column)):
        parse_number(table, row, column, text)
    raise AssertionError("unreachable: a bad cell was not found")  # pragma: no cover


def try_numbers(cells: list[str], *, slow: bool = False) -> np.ndarray | None:
    """The cells as float64 (NaN and inf included), or None if one is not a number."""
    try:
        if slow:
            return np.array(cells, dtype=np.str_).astype(np.float64)
        return np.array(cells, dtype=np.float64)
    except ValueError:
        return None


def is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
