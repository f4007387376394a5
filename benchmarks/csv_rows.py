"""Typed result rows in CSV files that are complete at every moment (written atomically).

A benchmark that writes its rows as they arrive rewrites the whole CSV to a temporary file and
renames it over the old one, so a killed run leaves a valid file, and reading it back drops any
row that does not parse (:func:`read_csv`). Column types: ``str``, ``int``, ``float`` (written
with ``repr``, read back bit-exactly), ``"bool"`` and ``"array"`` (space-separated floats).

Examples
--------
>>> import tempfile, pathlib
>>> path = pathlib.Path(tempfile.mkdtemp()) / "rows.csv"
>>> write_csv(path, [{"a": 1, "b": 0.1}], {"a": int, "b": float})
>>> read_csv(path, {"a": int, "b": float})
[{'a': 1, 'b': 0.1}]
"""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

__all__ = ["to_text", "from_text", "write_csv", "write_text", "read_csv"]


def to_text(value: Any) -> str:
    """One CSV cell: floats with ``repr`` (exact), arrays as space-separated floats.

    Parameters
    ----------
    value : object
        The cell's value.
    """
    if isinstance(value, np.ndarray):
        return " ".join(repr(float(v)) for v in value)
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def from_text(text: str, kind: Any) -> Any:
    """Parse one CSV cell written by :func:`to_text` as ``kind``.

    Parameters
    ----------
    text : str
        The cell.
    kind : type or {"bool", "array"}
        Its column's kind.

    Raises
    ------
    ValueError
        If the text is not of that kind.
    """
    if kind == "array":
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    if kind == "bool":
        if text not in ("True", "False"):
            raise ValueError(f"not a bool: {text!r}")
        return text == "True"
    return kind(text)


def write_csv(path: str | os.PathLike, rows: list[dict[str, Any]], fields: Mapping[str, Any]) -> None:
    """Write ``rows`` (the columns of ``fields``, in order) to ``path`` atomically.

    Parameters
    ----------
    path : path
        The CSV.
    rows : list of dict
        Rows with at least the keys of ``fields``.
    fields : mapping
        Column name -> kind.
    """
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(fields))
        writer.writeheader()
        writer.writerows({f: to_text(r[f]) for f in fields} for r in rows)
    os.replace(tmp, path)  # atomic: the file is complete at any point


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically.

    Parameters
    ----------
    path : path
        The file.
    text : str
        Its content.
    """
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def read_csv(path: str | os.PathLike, fields: Mapping[str, Any], *, absent: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """Read rows back with their types, dropping any row that does not parse.

    Parameters
    ----------
    path : path
        The CSV (missing: no rows).
    fields : mapping
        Column name -> kind.
    absent : mapping, optional
        The value of a column that the file's header lacks (a file written before the column
        existed); a column missing from the header and from ``absent`` drops every row.

    Returns
    -------
    list of dict
    """
    path = Path(path)
    if not path.exists():
        return []
    rows = []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = set(reader.fieldnames or ())
        defaults = {f: v for f, v in (absent or {}).items() if f not in header}
        for raw in reader:
            try:
                rows.append({f: defaults[f] if f in defaults else from_text(raw[f], kind) for f, kind in fields.items()})
            except (KeyError, TypeError, ValueError):
                continue
    return rows
