"""Benchmark: the analysis commands on long sessions (issue 15, part 2).

Makes simulated pedalling sessions of 1 min, 10 min, 1 h and 2 h (`legcap simulate`, once: they
are kept under `--work` and reused), then runs each command on each, every run in its own
process so that its peak memory (VmHWM, the child's `ru_maxrss`) is its own:

- evaluate, report, export (csv and sto), pedalling, tune — through `legcap.cli.main`, outputs
  into the work folder;
- replay: what the dashboard computes over a whole replay with a reference
  (legcap.dashboard.parameters → `legcap.session_scores.score_session`, its Table 1 over the whole
  session and its error CDF).

Prints per command and length: time (s), peak memory (MB), the excess over the same command on
the 1-minute session, that excess divided by the added samples' size as float64 (5 sensors × 7
values — quaternion and gyroscope — per tick; target ≤ 5×), growth per hour (s/h, MB/h between
the two longest lengths), the ratio of 1 h to 10 min (≈ 6 when linear), and `report / evaluate`
at 1 h, both measured in this run (target ≤ 1.5×): the median over `--rounds` interleaved pairs
of the ratio of their CPU times.

Run from the project root:

    python bench/bench_long.py                      # 1 min, 10 min, 1 h
    python bench/bench_long.py --hours 2            # and 2 h
    python bench/bench_long.py --only report,evaluate --work /tmp/legcap-long
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

RATE_HZ = 60.0
SAMPLE_BYTES = 5 * 7 * 8  # per tick: 5 sensors × (4 quaternion + 3 gyroscope) float64
COMMANDS = ("evaluate", "report", "export-csv", "export-sto", "pedalling", "tune", "replay")


def _cli_args(command: str, session: Path, out: Path) -> list[str]:
    if command == "report":
        return ["report", str(session), "--out", str(out / "report.html"), "--force"]
    if command.startswith("export-"):
        to = command.split("-", 1)[1]
        return ["export", str(session), "--to", to, "--out", str(out / f"x.{to}"), "--force"]
    return [command, str(session)]


def _replay_statistics(session: Path) -> None:
    """What the dashboard holds and computes over a whole replay with a reference."""
    from legcap.config import load_config
    from legcap.formats.session import read_session
    from legcap.processing import process_session, read_recordings
    from legcap.session_scores import score_session

    s = read_session(session, load_config())
    reference = s.read_reference()
    assert reference is not None, "the simulated session has a reference"
    scores = score_session(process_session(read_recordings(s), s.config), reference)
    scores.rmse_cm(0, scores.n_ticks)
    scores.rmse_cm(scores.n_ticks - round(10 * RATE_HZ), scores.n_ticks)
    _ = scores.cdf


def child(command: str, session: Path, out: Path, result: Path) -> None:
    """Run one command in this process; write its time and this process's peak memory."""
    t = time.perf_counter()
    if command == "replay":
        _replay_statistics(session)
        code = 0
    else:
        from legcap.cli import main

        code = main([*_cli_args(command, session, out), "--quiet"])
    seconds = time.perf_counter() - t
    use = resource.getrusage(resource.RUSAGE_SELF)
    cpu = use.ru_utime + use.ru_stime  # the whole process's, imports included
    result.write_text(
        json.dumps({"s": seconds, "cpu": cpu, "peak_mb": use.ru_maxrss / 1024, "code": code})
    )


def make_session(work: Path, seconds: int) -> Path:
    folder = work / f"pedalling-{seconds}s"
    if not (folder / "session.yaml").is_file():
        say(f"simulating {seconds} s of pedalling into {folder}")
        cmd = [sys.executable, "-m", "legcap", "simulate", str(folder), "--seconds", str(seconds)]
        subprocess.run([*cmd, "--quiet"], check=True, stdout=subprocess.DEVNULL)
    return folder


def say(message: str) -> None:
    print(f"bench_long: {message}", file=sys.stderr, flush=True)


def measure(command: str, session: Path, work: Path) -> dict[str, Any]:
    out = work / "out"
    out.mkdir(exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=work, suffix=".json", delete=False) as fh:
        result = Path(fh.name)
    try:
        subprocess.run(
            [sys.executable, __file__, "--child", command, str(session), str(out), str(result)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        got: dict[str, Any] = json.loads(result.read_text())
    finally:
        result.unlink(missing_ok=True)
    if got["code"] != 0:
        raise SystemExit(f"bench_long: {command} {session} exited {got['code']}")
    return got


def _fmt_row(command: str, seconds: int, m: dict[str, Any], base: dict[str, Any]) -> str:
    ticks = round(seconds * RATE_HZ) - round(60 * RATE_HZ)
    excess = m["peak_mb"] - base["peak_mb"]
    added = ticks * SAMPLE_BYTES / 2**20
    ratio = f"{excess / added:5.1f}×" if added > 0 else "    –"
    return (
        f"{command:<11} {_length(seconds):>6} {m['s']:8.2f} {m['peak_mb']:9.0f} "
        f"{excess:9.0f} {ratio:>7}"
    )


def _length(seconds: int) -> str:
    return f"{seconds // 3600} h" if seconds >= 3600 else f"{seconds // 60} min"


def report(results: dict[str, dict[int, dict[str, Any]]], lengths: list[int]) -> list[str]:
    lines = [
        f"load average at the start: {LOAD_AT_START}; at the end: {_load()}",
        f"{'command':<11} {'length':>6} {'time s':>8} {'peak MB':>9} {'over 1min':>9} "
        f"{'/ data':>7}",
    ]
    for command, by_len in results.items():
        base = by_len[60]
        lines += [_fmt_row(command, s, by_len[s], base) for s in lengths]
    lines.append("")
    a, b = lengths[-2], lengths[-1]
    lines.append(
        f"growth per hour ({_length(a)} → {_length(b)}) and linearity (1 h / 10 min; 6 = linear)"
    )
    for command, by_len in results.items():
        hours = (b - a) / 3600
        ds = (by_len[b]["s"] - by_len[a]["s"]) / hours
        dm = (by_len[b]["peak_mb"] - by_len[a]["peak_mb"]) / hours
        lin = ""
        if 600 in by_len and 3600 in by_len:
            t_ratio = (by_len[3600]["s"] - by_len[60]["s"]) / (by_len[600]["s"] - by_len[60]["s"])
            m_ratio = (by_len[3600]["peak_mb"] - by_len[60]["peak_mb"]) / max(
                1e-9, by_len[600]["peak_mb"] - by_len[60]["peak_mb"]
            )
            lin = f"   time {t_ratio:4.1f}×, memory {m_ratio:4.1f}× (both over the 1-min run)"
        lines.append(f"{command:<11} {ds:7.1f} s/h {dm:7.0f} MB/h{lin}")
    return lines


def report_over_evaluate(session: Path, work: Path, rounds: int) -> str:
    """`report / evaluate` on one session: `rounds` interleaved pairs (the order reversed every
    other round), the median of the per-round ratios in process CPU time (which another
    process's load does not inflate as it does wall time), wall time beside it."""
    cpu, wall = [], []
    for i in range(rounds):
        order = ("evaluate", "report") if i % 2 == 0 else ("report", "evaluate")
        got = {command: measure(command, session, work) for command in order}
        cpu.append(got["report"]["cpu"] / got["evaluate"]["cpu"])
        wall.append(got["report"]["s"] / got["evaluate"]["s"])
        say(f"report / evaluate, round {i + 1}: CPU {cpu[-1]:.2f}, wall {wall[-1]:.2f}")
    return (
        f"report(1 h) / evaluate(1 h) = {statistics.median(cpu):.2f} in CPU time, median of "
        f"{rounds} interleaved rounds ({min(cpu):.2f}–{max(cpu):.2f}; wall "
        f"{statistics.median(wall):.2f}) (target ≤ 1.5)"
    )


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


LOAD_AT_START = _load()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--hours", type=float, default=1.0, help="longest session, 1 or 2 (default 1)")
    p.add_argument("--work", help="keep the sessions here (default: a temporary folder)")
    p.add_argument("--only", help="comma-separated commands (default all)")
    p.add_argument(
        "--rounds", type=int, default=3, help="interleaved report/evaluate pairs on 1 h (default 3)"
    )
    p.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        child(args.child[0], Path(args.child[1]), Path(args.child[2]), Path(args.child[3]))
        return
    commands = args.only.split(",") if args.only else list(COMMANDS)
    lengths = [60, 600, 3600] + ([7200] if args.hours >= 2 else [])
    with tempfile.TemporaryDirectory(prefix="legcap-bench-long-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        sessions = {s: make_session(work, s) for s in lengths}
        results: dict[str, dict[int, dict[str, Any]]] = {c: {} for c in commands}
        for s in lengths:
            for command in commands:
                m = results[command][s] = measure(command, sessions[s], work)
                say(f"{command} on {_length(s)}: {m['s']:.2f} s, peak {m['peak_mb']:.0f} MB")
        lines = report(results, lengths)
        if {"report", "evaluate"} <= set(commands) and args.rounds > 0:
            lines += ["", report_over_evaluate(sessions[3600], work, args.rounds)]
        print("\n".join(lines))


if __name__ == "__main__":
    main()
