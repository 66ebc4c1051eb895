"""Rows of comma-separated numbers, fast, with bad lines tolerated (the data block of a DOT CSV
file, app/formats/dotcsv.py): numpy parses whole blocks, and only a block with a bad line is read
line by line, so one torn or garbled line costs little and is reported with its line number.

This module only parses text; what the columns mean is dotcsv.py's business.
"""

from __future__ import annotations

import io
import math

import numpy as np

from legcap.types import Array, IntArray

#: What empty fields at the end of a line are made of (Variant B pads with commas).
_PAD = ", \t"
#: Longest data line read (characters); a DOT line is about 150. A longer one is a bad line, and
#: a block holding one skips numpy, whose parser takes ~10 bytes of memory per byte of a line.
MAX_LINE_CHARS = 4096


def _load_block(data: bytes) -> Array | None:
    """Comma-separated numbers, one row per line → `(rows, fields)` floats, or None when any line
    has another field count or any cell is not a number. (numpy's C parser reads a byte stream
    about a third faster than a text stream; encoding the ASCII block costs almost nothing.)"""
    try:
        return np.loadtxt(
            io.BytesIO(data), delimiter=",", comments=None, ndmin=2, encoding="latin-1"
        )
    except ValueError:
        return None


def _parse_line(line: str, names: tuple[str, ...]) -> list[float] | str | None:
    """One data line → its values, the reason it is bad, or None for a blank line."""
    # Trailing empty fields are padding (Variant B style) or a row torn after a comma.
    if len(line) > MAX_LINE_CHARS:
        return f"a line of {len(line)} characters (at most {MAX_LINE_CHARS})"
    text = line.strip().rstrip(_PAD)
    if not text:
        return None
    cells = text.split(",")
    if len(cells) != len(names):
        return f"expected {len(names)} fields, found {len(cells)}"
    values = []
    for name, cell in zip(names, cells, strict=True):
        try:
            if "_" in cell:  # float() takes 1_000; numpy and every DOT producer do not
                raise ValueError
            value = float(cell)
        except ValueError:
            return f"a field is not a number ({name}: {cell.strip()[:20]!r})"
        if math.isinf(value):
            return f"a field is not a finite number ({name}: {cell.strip()[:20]!r})"
        values.append(value)
    return values


def _parse_lines(
    lines: list[str], first_line: int, names: tuple[str, ...]
) -> tuple[Array, IntArray, list[tuple[int, str]]]:
    """The slow path, line by line: (table, kept lines' numbers, bad lines with reasons)."""
    rows: list[list[float]] = []
    numbers: list[int] = []
    bad: list[tuple[int, str]] = []
    for i, line in enumerate(lines):
        parsed = _parse_line(line, names)
        if isinstance(parsed, str):
            bad.append((first_line + i, parsed))
        elif parsed is not None:
            rows.append(parsed)
            numbers.append(first_line + i)
    table = np.array(rows, dtype=float).reshape(len(rows), len(names))
    return table, np.array(numbers, dtype=np.int64), bad


#: Bytes per block handed to numpy at once: a bad line costs the per-line path only its block.
_CHUNK_BYTES = 1 << 18


def _end_of_content(text: str, start: int) -> int:
    """The end of `text[start:]` without its trailing whitespace, found 4 kB at a time: neither a
    copy of the whole text (`rstrip`) nor a Python step per character (a file padded with
    megabytes of blanks)."""
    end = len(text)
    while end > start:
        tail = text[max(start, end - 4096) : end]
        kept = len(tail.rstrip())
        end -= len(tail) - kept
        if kept:
            break
    return end


def parse_rows(
    text: str, first_line: int, names: tuple[str, ...], start: int = 0
) -> tuple[Array, IntArray, list[tuple[int, str]]]:
    """The data block (`text[start:]`, `\n` line ends) → `(rows, len(names))` floats, the kept
    lines' numbers (`first_line` = the block's first line), and (line number, reason) for each
    line that does not parse. Blank lines are layout, neither kept nor bad.

    `nan` is a value (our session files write it for a sensor without a gyroscope; the counters
    are checked later), an infinity is a bad line.

    Fast path: blocks of about 256 kB, each encoded and given to one `numpy.loadtxt` call,
    accepted only when it yields one row per line, the right number of fields and no infinity
    (loadtxt itself rejects a line with another field count or a cell that is not a number); a
    block that fails goes line by line. The last lines are looked at alone first — a crash leaves
    a torn last line, the PC SDK ends its logs with lines holding only a time stamp — so such
    files stay fast. Memory: the rows go straight into one table sized from the line count, and
    the text is never copied whole (a 1-hour sensor file is 21 MB of text, 17 MB of table).
    """
    n_cols = len(names)
    end = _end_of_content(text, start)
    if end <= start:
        return np.empty((0, n_cols)), np.empty(0, np.int64), []
    first_end = text.find("\n", start, end)
    if text[start : first_end if first_end >= 0 else end].rstrip().endswith(","):
        # rows padded with empty fields (Variant B style): drop them so numpy can take the block
        text = "\n".join(ln.rstrip(_PAD) for ln in text[start:end].split("\n"))
        start, end = 0, len(text)

    head_end = end  # text[start:head_end] is the head for the fast path, the rest the peeled tail
    for _ in range(8):
        line_start = max(text.rfind("\n", start, head_end) + 1, start)
        if isinstance(_parse_line(text[line_start:head_end], names), list):
            break
        head_end = max(line_start - 1, start)
        if head_end == start:
            break
    lines = text.count("\n", start, end) + 1
    table, numbers = np.empty((lines, n_cols)), np.empty(lines, np.int64)
    kept = 0
    bad: list[tuple[int, str]] = []

    def keep(rows: Array, rows_lines: IntArray) -> None:
        nonlocal kept
        table[kept : kept + rows.shape[0]] = rows
        numbers[kept : kept + rows.shape[0]] = rows_lines
        kept += rows.shape[0]

    line, pos = first_line, start
    while pos < head_end:
        stop = text.find("\n", min(pos + _CHUNK_BYTES, head_end), head_end)
        stop = head_end if stop < 0 else stop
        chunk = text[pos:stop]
        n = chunk.count("\n") + 1
        fits = len(chunk) <= _CHUNK_BYTES + MAX_LINE_CHARS  # else a line is far too long
        block = _load_block(chunk.encode("utf-8")) if fits and chunk.strip() else None
        if block is not None and block.shape == (n, n_cols) and not np.isinf(block).any():
            keep(block, np.arange(line, line + n, dtype=np.int64))
        else:
            t, no, b = _parse_lines(chunk.split("\n"), line, names)
            keep(t, no)
            bad += b
        line, pos = line + n, stop + 1
    if head_end < end:
        tail = text[head_end:end].split("\n")
        if head_end > start:
            tail = tail[1:]  # text[head_end] is the newline that ends the head
        t, no, b = _parse_lines(tail, line, names)
        keep(t, no)
        bad += b
    if kept < lines:  # blank or bad lines: a table of the kept rows, not a view of the larger one
        return table[:kept].copy(), numbers[:kept].copy(), bad
    return table, numbers, bad
