"""A campaign's table: one row per mission, as ``table.csv`` (and ``rows.jsonl``, the same rows
as they came, one JSON object a line).

The leading columns say which mission and how it went (``LEADING_COLUMNS``), then every
``pass.<criterion>``, then every figure in name order. A figure a row lacks (an errored mission,
a team without followers) is an empty cell.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

TABLE_FILE = "table.csv"
ROWS_FILE = "rows.jsonl"
LEADING_COLUMNS = ("mission", "solver", "pass", "error", "wall_s", "file", "host")


def columns_of(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The table's columns for ``rows``: the leading ones, the verdicts, then the figures."""
    names = {key for row in rows for key in row}
    verdicts = sorted(name for name in names if name.startswith("pass."))
    rest = sorted(names - set(LEADING_COLUMNS) - set(verdicts))
    return [*LEADING_COLUMNS, *verdicts, *rest]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_table(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """``rows`` as a CSV at ``path``, sorted by mission; written beside and renamed, so a reader
    never sees half a table."""
    columns = columns_of(rows)
    temporary = path.with_name(path.name + ".tmp")
    with open(temporary, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        for row in sorted(rows, key=lambda r: (str(r.get("mission")), str(r.get("solver")))):
            writer.writerow([_cell(row.get(column)) for column in columns])
    os.replace(temporary, path)
    return path


def read_rows(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of a campaign folder, from its ``rows.jsonl`` (typed as they were written)."""
    path = Path(out_dir) / ROWS_FILE
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
