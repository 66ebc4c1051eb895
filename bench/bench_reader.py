"""Benchmark of the DOT CSV reader against numpy.loadtxt and the stdlib csv module.

Writes a clean 1-hour 60 Hz sensor file in our session format (216000 rows, written with
`session_csv_header` + `format_session_rows`, 12 header lines) to a temporary folder, checks that
all three readers get the same numbers, then times each, best of `--repeats`:

1. `legcap.formats.dotcsv.read_dot_csv` — the whole reader: header, producer, parse, bad-line
   checks, clock unwrapping, quaternion and gyroscope arrays;
2. `numpy.loadtxt(path, delimiter=",", skiprows=12)` — numpy's C parser on the bare table;
3. the stdlib `csv` module: skip 12 lines, `float()` every cell of every row (lists of floats,
   no array: the cheapest csv version).

Targets: the reader faster than `csv`, and at least half as fast as `loadtxt`.

Run from the project root:

    python bench/bench_reader.py                  # 216000 rows, best of 5
    python bench/bench_reader.py --rows 36000 --repeats 3
    python bench/bench_reader.py --json           # the figures as one JSON object
"""

from __future__ import annotations

import argparse
import csv
import gc
import json
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from legcap.formats.dotcsv import format_session_rows, read_dot_csv, session_csv_header

RATE_HZ = 60.0
HEADER_LINES = 12  # sep, 8 key lines, the legcap line, the empty line, the column row
TARGET_VS_CSV = 1.0  # reader / csv, at least
TARGET_VS_LOADTXT = 0.5  # reader / loadtxt, at least


def write_file(folder: Path, rows: int, seed: int = 0) -> Path:
    """A clean session-format sensor file of `rows` samples at 60 Hz that wraps its clock once
    (so the unwrapping is exercised on the timed path, as in any session longer than 71 min)."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(rows) * 1e6 / RATE_HZ).astype(np.int64)
    t += 2**32 - t[rows // 2]  # the wrap half-way (format_session_rows writes t mod 2³²)
    q = rng.normal(size=(rows, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gyr = rng.normal(scale=2.0, size=(rows, 3))  # rad/s
    pc = 1 + np.arange(rows, dtype=np.int64)
    path = folder / "pelvis.csv"
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(session_csv_header("pelvis", RATE_HZ, "2025-01-01_10:00:00_000 UTC"))
        fh.write(format_session_rows(pc, t, q, gyr))
    return path


def read_with_loadtxt(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=HEADER_LINES)


def read_with_csv(path: Path) -> list[list[float]]:
    with open(path, newline="", encoding="utf-8") as fh:
        for _ in range(HEADER_LINES):
            next(fh)
        return [[float(cell) for cell in row] for row in csv.reader(fh)]


def best_time(fn: Callable[[], Any], repeats: int) -> float:
    """The best wall time of `repeats` calls (s), with the garbage collector held off."""
    best = np.inf
    for _ in range(repeats):
        gc.collect()
        gc.disable()
        try:
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        finally:
            gc.enable()
    return float(best)


def check_agreement(path: Path, rows: int) -> None:
    """All three readers must see the same table before any of them is timed."""
    rec = read_dot_csv(path)
    table = read_with_loadtxt(path)
    via_csv = np.array(read_with_csv(path))
    ours = np.column_stack([rec.columns[name] for name in rec.column_names])
    problems = []
    if rec.rows != rows or rec.bad_lines or rec.producer != "legcap":
        problems.append(f"reader: {rec.rows} rows, {len(rec.bad_lines)} bad, {rec.producer}")
    if not (np.array_equal(ours, table) and np.array_equal(table, via_csv)):
        problems.append("the three readers parse different numbers")
    if np.any(np.diff(rec.time_us) != np.diff(table[:, 1].astype(np.int64)) % 2**32):
        problems.append("unwrapped clock does not follow SampleTimeFine")
    if problems:
        sys.exit("bench_reader: " + "; ".join(problems))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, default=216_000, help="rows (default 1 h at 60 Hz)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per reader")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="legcap-bench-") as tmp:
        path = write_file(Path(tmp), args.rows)
        size_mb = path.stat().st_size / 1e6
        check_agreement(path, args.rows)
        seconds = {
            "read_dot_csv": best_time(lambda: read_dot_csv(path), args.repeats),
            "numpy.loadtxt": best_time(lambda: read_with_loadtxt(path), args.repeats),
            "csv": best_time(lambda: read_with_csv(path), args.repeats),
        }
    rows_per_s = {name: args.rows / s for name, s in seconds.items()}
    vs_csv = seconds["csv"] / seconds["read_dot_csv"]
    vs_loadtxt = seconds["numpy.loadtxt"] / seconds["read_dot_csv"]
    result = {
        "rows": args.rows,
        "file_mb": round(size_mb, 2),
        "repeats": args.repeats,
        "seconds": seconds,
        "rows_per_s": rows_per_s,
        "reader_vs_csv": vs_csv,
        "reader_vs_loadtxt": vs_loadtxt,
        "targets_met": vs_csv >= TARGET_VS_CSV and vs_loadtxt >= TARGET_VS_LOADTXT,
        "python": platform.python_version(),
        "numpy": np.__version__,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.rows} rows, {size_mb:.1f} MB, best of {args.repeats} "
          f"(Python {result['python']}, numpy {result['numpy']})")  # fmt: skip
    for name, s in seconds.items():
        print(f"  {name:<14} {s * 1e3:8.1f} ms  {rows_per_s[name] / 1e6:6.3f} M rows/s")
    print(f"  read_dot_csv / csv     = {vs_csv:.2f}x  (target ≥ {TARGET_VS_CSV:g}x)")
    print(f"  read_dot_csv / loadtxt = {vs_loadtxt:.2f}x  (target ≥ {TARGET_VS_LOADTXT:g}x)")
    print("targets met" if result["targets_met"] else "TARGETS MISSED")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
