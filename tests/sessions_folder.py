"""A data folder of small simulated sessions for the index and progress tests (and
bench/bench_sessions.py): each session a few seconds of simulated pedalling with a known knee
range, its session.yaml given a subject and a start time the way the recorder writes them."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import yaml

from legcap.sources.simulator import SimulationSettings, simulate, write_simulation


def set_recording(folder: Path, **fields: Any) -> None:
    """Change session.yaml's `recording` fields (a subject, a start, a state)."""
    doc = yaml.safe_load((folder / "session.yaml").read_text(encoding="utf-8"))
    doc["recording"].update(fields)
    (folder / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")


def add_session(
    root: Path,
    name: str,
    *,
    subject: str | None,
    started: str,
    knee_deg: tuple[float, float] = (30.0, 110.0),
    cadence_rpm: float = 60.0,
    seconds: float = 12.0,
    seed: int = 0,
    side: str | None = None,
    like: Path | None = None,
) -> Path:
    """A session `root/sessions/name` of simulated pedalling (knee flexion over `knee_deg`, °)
    started at `started` ("2026-01-10_09:30:00_000 UTC", as the recorder writes it); a copy of
    the folder `like` instead when given (fast: no simulation)."""
    out = root / "sessions" / name
    if like is not None:
        shutil.copytree(like, out)
    else:
        settings = SimulationSettings(
            seconds=seconds, seed=seed, knee_flexion_deg=knee_deg, cadence_rpm=cadence_rpm
        )
        write_simulation(out, simulate(settings))
    rec: dict[str, Any] = {"started": started}
    if subject is not None:
        rec["subject"] = {"id": subject} | ({"affected_side": side} if side else {})
    set_recording(out, **rec)
    return out


def add_broken(root: Path, name: str = "broken") -> Path:
    """A folder whose session.yaml is not a session's."""
    out = root / "sessions" / name
    out.mkdir(parents=True)
    (out / "session.yaml").write_text("format: something-else/9\n", encoding="utf-8")
    return out
