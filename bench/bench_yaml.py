"""Benchmark: an alias-bomb session.yaml read the old way against legcap's reader.

The old way is what legcap did before app/formats/yamlfile.py: `yaml.safe_load` and then `repr`
of the value (an error message quoting it). `safe_load` itself builds shared references, so it is
quick; the `repr` writes every one of the `fan_out ** levels` strings out. legcap's reader refuses
the file at its first anchor.

Each reading runs in its own subprocess under `RLIMIT_AS` (default 1 GB), so the old way cannot
take the machine down: with the full bomb it ends in a MemoryError or is killed after `--timeout`
seconds, so the old way is also timed with a smaller bomb (`--old-levels`) that fits. Printed per reading: wall time of the
read (s), the child's peak RSS (MB) and its growth during the read (MB; the interpreter with
PyYAML and legcap's reader imported is the baseline), and the ratios old / ours.

Run from the project root:

    python bench/bench_yaml.py                   # 12-level bomb for both, and 7 levels for the old way
    python bench/bench_yaml.py --old-levels 8 --cap-mb 2000
    python bench/bench_yaml.py --json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

#: The child: set the address-space cap, read the file one way, report as one JSON line.
_CHILD = r"""
import json, resource, sys, time
cap, how, path = int(sys.argv[1]), sys.argv[2], sys.argv[3]
resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
import yaml
from legcap.errors import UserError
from legcap.formats.yamlfile import read_yaml
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3
before = rss()
t0 = time.perf_counter()
outcome = "read"
try:
    if how == "old":
        with open(path, encoding="utf-8") as fh:
            outcome = f"read; repr of {len(repr(yaml.safe_load(fh))):,} characters"
    else:
        read_yaml(path)
except UserError as exc:
    outcome = f"refused: {exc}"
except MemoryError:
    outcome = "MemoryError at the cap"
seconds = time.perf_counter() - t0
print(json.dumps({"seconds": seconds, "rss_mb": rss(), "growth_mb": rss() - before,
                  "outcome": outcome}))
"""


def alias_bomb(levels: int, fan_out: int = 10) -> str:
    """The test suite's bomb (tests/test_hostile_yaml.py): `fan_out ** levels` strings."""
    lines = ["recording:", "  laugh00: &laugh00 [" + ", ".join(['"lol"'] * fan_out) + "]"]
    for i in range(1, levels):
        refs = ", ".join([f"*laugh{i - 1:02}"] * fan_out)
        lines.append(f"  laugh{i:02}: &laugh{i:02} [{refs}]")
    return "\n".join(lines) + "\n"


def read_in_child(how: str, path: Path, cap_bytes: int, timeout_s: float) -> dict[str, Any]:
    try:
        done = subprocess.run(
            [sys.executable, "-c", _CHILD, str(cap_bytes), how, str(path)],
            capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return {"seconds": None, "growth_mb": None, "rss_mb": None,
                "outcome": f"still expanding after {timeout_s:g} s; killed"}  # fmt: skip
    if done.returncode != 0:
        tail = (done.stderr.strip().splitlines() or ["?"])[-1]
        return {"seconds": None, "growth_mb": None, "rss_mb": None, "outcome": f"died: {tail}"}
    result: dict[str, Any] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", type=int, default=12, help="levels of the full bomb (default 12)")
    ap.add_argument(
        "--old-levels", type=int, default=7, help="levels the old way is timed on (default 7)"
    )
    ap.add_argument("--cap-mb", type=int, default=1000, help="RLIMIT_AS of each child (MB)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds before a child is killed")
    ap.add_argument("--json", action="store_true", help="the figures as one JSON object")
    args = ap.parse_args()
    cap = args.cap_mb * 1_000_000
    rows: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for levels in sorted({args.levels, args.old_levels}):
            path = Path(tmp) / f"bomb{levels}.yaml"
            path.write_text(alias_bomb(levels))
            for how in ("old", "ours"):
                row = read_in_child(how, path, cap, args.timeout)
                row["bytes"] = path.stat().st_size
                rows[f"{how}, {levels} levels"] = row
    old, ours = rows[f"old, {args.old_levels} levels"], rows[f"ours, {args.old_levels} levels"]
    ratios = {
        key: old[key] / ours[key] if old[key] and ours[key] else None
        for key in ("seconds", "rss_mb")
    }
    if args.json:
        print(json.dumps({"cap_mb": args.cap_mb, "readings": rows, "old_over_ours": ratios}))
        return 0
    print(f"alias-bomb session.yaml, each reading in a subprocess under RLIMIT_AS {args.cap_mb} MB")
    print(f"{'reading':<20}{'bytes':>7}{'time (s)':>11}{'RSS (MB)':>10}{'growth':>8}  outcome")

    def fmt(v: float | None, spec: str) -> str:
        return "–" if v is None else format(v, spec)

    for name, r in rows.items():
        print(
            f"{name:<20}{r['bytes']:>7}{fmt(r['seconds'], '.4f'):>11}"
            f"{fmt(r['rss_mb'], '.0f'):>10}{fmt(r['growth_mb'], '.1f'):>8}  {r['outcome'][:72]}"
        )
    print(
        f"old / ours at {args.old_levels} levels: time ×{fmt(ratios['seconds'], '.0f')}, "
        f"peak RSS ×{fmt(ratios['rss_mb'], '.1f')}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
