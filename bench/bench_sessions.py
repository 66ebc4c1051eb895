"""Benchmark: listing a data folder of N sessions through the session index (app/session_index.py).

Makes N small real sessions (a few seconds of simulated pedalling each: `--distinct` simulated,
the rest copies, each with its own subject and start in session.yaml), one broken folder and one
still being recorded, then times, in one run:

- (a) the first build: `SessionIndex(root).refresh()` on a data folder without index.sqlite
  (every folder read and run through the data path);
- (b) the Sessions panel opening: a new `SessionIndex(root)`, `refresh()` with nothing changed
  and `entries()` (median of `--repeat`);
- (c) the same after one folder changed (one summary);
- the peer: reading every session.yaml with legcap.formats.yamlfile.read_yaml — the least a
  list without an index must do, before any number is known.

Prints each time (s) and the ratios peer / (b). The target (issue 14): (b) under 1 s for 200.

Run from the project root:

    python bench/bench_sessions.py              # 200 sessions
    python bench/bench_sessions.py --sessions 500 --json
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from legcap.formats.yamlfile import dump_yaml, read_yaml
from legcap.session_index import SessionIndex
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation


def _set_recording(folder: Path, **fields: Any) -> None:
    doc = read_yaml(folder / "session.yaml")
    doc["recording"].update(fields)
    with open(folder / "session.yaml", "w", encoding="utf-8") as fh:
        dump_yaml(doc, fh)


def make_folder(root: Path, n: int, distinct: int, seconds: float) -> None:
    """N sessions of 20 subjects over N days, one broken folder, one in progress."""
    sessions = root / "sessions"
    made = []
    for i in range(n):
        out = sessions / f"session-{i:04d}"
        if i < distinct:
            settings = SimulationSettings(
                seconds=seconds, seed=i, knee_flexion_deg=(30.0, 90.0 + 2 * i)
            )
            write_simulation(out, simulate(settings))
            made.append(out)
        else:
            shutil.copytree(made[i % distinct], out)
        day = 1 + i % 28
        _set_recording(
            out,
            started=f"2026-{1 + i // 28 % 12:02d}-{day:02d}_10:00:00_000 UTC",
            subject={"id": f"P{i % 20:02d}"},
        )
    (sessions / "broken").mkdir()
    (sessions / "broken" / "session.yaml").write_text("format: nope\n", encoding="utf-8")
    shutil.copytree(made[0], sessions / "recording-now")
    _set_recording(sessions / "recording-now", state="in_progress")


def _timed(fn: Any) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def run(n: int, distinct: int, seconds: float, repeat: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="legcap-bench-sessions-") as tmp:
        root = Path(tmp) / "data"
        make_folder(root, n, distinct, seconds)
        first = _timed(lambda: SessionIndex(root).refresh())

        def panel_opens() -> None:
            index = SessionIndex(root)
            index.refresh()
            index.entries()

        opening = statistics.median(_timed(panel_opens) for _ in range(repeat))
        entries = SessionIndex(root).entries()
        folders = sorted((root / "sessions").iterdir())

        def read_every_yaml() -> None:
            for folder in folders:
                try:
                    read_yaml(folder / "session.yaml")
                except Exception:  # the broken one
                    pass

        peer = statistics.median(_timed(read_every_yaml) for _ in range(repeat))
        _set_recording(root / "sessions" / "session-0001", subject={"id": "P99"})
        one_changed = _timed(panel_opens)
    states: dict[str, int] = {}
    for e in entries:
        states[e.state] = states.get(e.state, 0) + 1
    return {
        "sessions": n,
        "listed": len(entries),
        "states": states,
        "first_build_s": first,
        "panel_opening_s": opening,
        "one_changed_s": one_changed,
        "peer_read_every_session_yaml_s": peer,
        "peer_over_panel_opening": peer / opening,
        "first_build_over_panel_opening": first / opening,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sessions", type=int, default=200, help="how many sessions (default 200)")
    p.add_argument("--distinct", type=int, default=10, help="how many are simulated, not copied")
    p.add_argument("--seconds", type=float, default=6.0, help="each session's length, s")
    p.add_argument("--repeat", type=int, default=5, help="runs of each timing (median)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args()
    r = run(args.sessions, min(args.distinct, args.sessions), args.seconds, args.repeat)
    if args.json:
        print(json.dumps(r))
        return
    print(f"{r['sessions']} sessions + a broken folder + one being recorded: {r['listed']} listed")
    print(f"states: {r['states']}")
    print(f"(a) first build (every folder summarised)     {r['first_build_s']:8.3f} s")
    print(f"(b) panel opening (refresh + entries, median)  {r['panel_opening_s']:8.3f} s")
    print(f"(c) panel opening after one folder changed     {r['one_changed_s']:8.3f} s")
    print(
        f"peer: read_yaml of every session.yaml (median) {r['peer_read_every_session_yaml_s']:8.3f} s"
    )
    print(
        f"ratios: peer / (b) = {r['peer_over_panel_opening']:.1f}×, "
        f"(a) / (b) = {r['first_build_over_panel_opening']:.0f}×"
    )


if __name__ == "__main__":
    main()
