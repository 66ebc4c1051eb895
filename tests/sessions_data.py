"""A data folder for the Sessions panel's tests: three sessions of one subject on three days and
one broken folder (shared by tests/test_sessions_panel.py and tests/test_hostile_reports.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml

from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

SUBJECT = "P-017"
#: (folder name, start time in session.yaml's format), oldest first.
SESSIONS = (
    ("2026-12-01 first", "2026-12-01_09:00:00_000 UTC"),
    ("2026-12-08 second", "2026-12-08_09:00:00_000 UTC"),
    ("2026-12-15 third", "2026-12-15_09:00:00_000 UTC"),
)
BROKEN = "broken-one"


def make_data_folder(root: Path) -> Path:
    """`root` as a data folder: sessions/ holds SESSIONS (simulated pedalling, 12 s each, of
    SUBJECT) and BROKEN (a session.yaml that is not YAML). Returns `root`."""
    sessions = root / "sessions"
    first = write_simulation(
        sessions / SESSIONS[0][0],
        simulate(SimulationSettings(seconds=12.0, seed=5, standing_s=3.0)),
    )
    for name, _ in SESSIONS[1:]:
        shutil.copytree(first, sessions / name)
    for name, started in SESSIONS:
        doc = yaml.safe_load((sessions / name / "session.yaml").read_text())
        doc["recording"] = {
            "state": "complete", "started": started, "ended": started,
            "subject": {"id": SUBJECT, "affected_side": "left", "notes": ""},
        }  # fmt: skip
        (sessions / name / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    (sessions / BROKEN).mkdir()
    (sessions / BROKEN / "session.yaml").write_text("format: [unclosed\n")
    return root
