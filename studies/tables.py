"""The one table writer: Markdown and CSV text from a header and rows of cells.

Every table the studies write (``report``, ``compare``, ``sweep``, ``transfer``, ``experts``)
goes through these two functions, so the tables look alike and a CSV always has the same columns
as its Markdown twin.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence


def markdown_table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """A GitHub-flavoured Markdown table; cells are written with ``str``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    return "\n".join(lines)


def csv_table(header: Sequence[str], rows: Iterable[Sequence]) -> str:
    """The same table as CSV (RFC 4180 quoting, one row a line)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()
