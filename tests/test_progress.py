"""A subject's progress (legcap.progress): the sessions of one subject oldest first, as terminal
text, JSON, an HTML section of the report and `legcap progress`; `--subject` on the commands that
make a session; hostile subjects refused in one line."""

from __future__ import annotations

import json
import math
import shutil
import threading
from pathlib import Path

import pytest
import yaml
from sessions_folder import add_broken, add_session

from legcap.cli import main
from legcap.progress import progress_html, progress_json, progress_table, subject_progress
from legcap.session_index import SessionIndex

EARLY = "2026-01-10_09:30:00_000 UTC"
LATE = "2026-03-02_16:00:00_000 UTC"
HOSTILE = "<img src=x onerror=alert(1)>\x1b[31m"


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """P1: a first session with a 60° knee range, a later one with 80°; P2: one session whose
    folder name is hostile markup; a broken folder; all summarised once."""
    root = tmp_path_factory.mktemp("data")
    first = add_session(root, "p1-jan", subject="P1", started=EARLY, knee_deg=(40, 100), seed=4)
    add_session(root, "p1-mar", subject="P1", started=LATE, seed=5)
    add_session(root, HOSTILE, subject="P2", started=EARLY, like=first)
    add_broken(root)
    SessionIndex(root).refresh()
    return root


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    status = main(list(argv))
    out, err = capsys.readouterr()
    return status, out, err


def test_a_subjects_sessions_come_oldest_first_with_their_knee_numbers(data):
    points = subject_progress(SessionIndex(data), "P1")
    assert [p.name for p in points] == ["p1-jan", "p1-mar"]
    roms = [math.degrees(p.knee_rom_rad["left"]) for p in points]
    assert roms == [pytest.approx(60, abs=4), pytest.approx(80, abs=4)]
    table = progress_table(points)
    assert "2026-01-10" in table and "2026-03-02" in table and "knee ROM L (°)" in table
    doc = progress_json("P1", points)
    assert doc["sessions"][0]["started"] == "2026-01-10T09:30:00Z"
    assert doc["sessions"][1]["knee_rom_deg"]["right"] == pytest.approx(80, abs=4)


def test_text_from_a_folder_is_escaped_in_the_table_and_the_html(data):
    points = subject_progress(SessionIndex(data), "P2")
    assert [p.name for p in points] == [HOSTILE]
    assert "\x1b" not in progress_table(points)
    page = progress_html(points, current=HOSTILE)
    assert "<img" not in page and "&lt;img" in page and "\x1b" not in page
    assert "<svg" in page and "font-weight:bold" in page


def test_legcap_progress_prints_text_json_and_writes_a_page(data, tmp_path, capsys):
    status, out, _ = run(capsys, "progress", "P1", "--data-dir", str(data), "--quiet")
    assert status == 0 and "p1-jan" in out and "2026-03-02" in out
    status, out, _ = run(capsys, "progress", "P1", "--data-dir", str(data), "--json")
    assert status == 0
    assert [s["name"] for s in json.loads(out)["sessions"]] == ["p1-jan", "p1-mar"]
    page = tmp_path / "progress.html"
    status, out, _ = run(capsys, "progress", "P1", "--data-dir", str(data), "--out", str(page))
    assert status == 0 and "Progress of subject P1" in page.read_text(encoding="utf-8")
    status, _, err = run(capsys, "progress", "P1", "--data-dir", str(data), "--out", str(page))
    assert status == 2 and err.count("\n") == 1  # never overwritten without --force


def test_an_unknown_subject_is_one_line_naming_the_known_ones(data, capsys):
    status, out, err = run(capsys, "progress", "P9", "--data-dir", str(data))
    assert status == 2 and out == "" and err.count("\n") == 1
    assert "2 subject(s) there" in err and "'P1'" in err and "\x1b" not in err


def test_the_report_of_a_session_in_a_data_folder_has_its_subjects_progress(data, capsys):
    out = data.parent / "report.html"
    session = data / "sessions" / "p1-mar"
    status, _, _ = run(capsys, "report", str(session), "--out", str(out), "--quiet")
    assert status == 0
    page = out.read_text(encoding="utf-8")
    assert "Progress of subject P1" in page and "p1-jan" in page


def test_import_and_replay_record_write_the_subject(data, tmp_path, capsys):
    source = data / "sessions" / "p1-jan"
    files = [str(source / f"{seg}.csv") for seg in ("pelvis", "thigh_left", "thigh_right")]
    files += [str(source / f"{seg}.csv") for seg in ("shank_left", "shank_right")]
    imported = tmp_path / "imported"
    argv = ["import", str(imported), *files, "--yes", "--quiet", "--subject", "P3"]
    status, _, err = run(capsys, *argv, "--affected-side", "right")
    assert status == 0, err
    rec = yaml.safe_load((imported / "session.yaml").read_text(encoding="utf-8"))["recording"]
    assert rec["subject"] == {"id": "P3", "affected_side": "right"}
    folder = tmp_path / "folder"
    shutil.copytree(data, folder)
    status, _, err = run(
        capsys, "replay", str(imported), "--no-dashboard", "--speed", "8", "--quiet",
        "--data-dir", str(folder), "--record", "again", "--subject", "P3",
    )  # fmt: skip
    assert status == 0, err
    again = folder / "sessions" / "again" / "session.yaml"
    assert yaml.safe_load(again.read_text(encoding="utf-8"))["recording"]["subject"] == {"id": "P3"}
    # The recording's end updated the data folder's index (in a thread of its own).
    for thread in threading.enumerate():
        if thread.name == "legcap-index":
            thread.join()
    listed = {e.name: e for e in SessionIndex(folder).entries()}  # no refresh
    assert listed["again"].subject == "P3" and listed["again"].state == "ok"


@pytest.mark.parametrize(
    "argv",
    [
        ["import", "OUT", "--subject", "a\x1b[31mb"],
        ["import", "OUT", "--subject", "x" * 10_000],
        ["import", "OUT", "--subject", "../x"],
        ["replay", "S", "--subject", "P1"],  # without --record: it would be unused
        ["import", "OUT", "--affected-side", "left"],  # without --subject
        ["progress", "a\nb"],
    ],
)
def test_a_hostile_or_unused_subject_is_one_line_and_exit_2(argv, tmp_path, capsys):
    argv = [str(tmp_path / a) if a in ("OUT", "S") else a for a in argv]
    status, out, err = run(capsys, *argv)
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and "\x1b" not in err and len(err) < 400
    assert not (tmp_path / "OUT").exists()


def test_uncalibrated_sessions_among_calibrated_ones_are_marked_and_said_not_comparable():
    """Regression (issue 14 trial): sessions on crooked straps, uncalibrated, read as progress."""
    from pathlib import Path

    from legcap.escaping import html
    from legcap.progress import UNCALIBRATED_NOTE, progress_html, progress_json, progress_table
    from legcap.session_index import SessionEntry

    points = [
        SessionEntry("a", Path("/d/sessions/a"), "ok", subject="P", started="2026-12-01T09:00:00Z",
                     duration_s=60.0, calibrated=True),
        SessionEntry("b", Path("/d/sessions/b"), "ok", subject="P", started="2026-12-08T09:00:00Z",
                     duration_s=60.0, calibrated=False),
    ]  # fmt: skip
    table = progress_table(points).splitlines()
    assert "calibrated" in table[0] and " yes " in table[1] and " no " in table[2]
    assert table[-1] == UNCALIBRATED_NOTE
    assert html(UNCALIBRATED_NOTE) in progress_html(points)
    assert [s["calibrated"] for s in progress_json("P", points)["sessions"]] == [True, False]
    assert UNCALIBRATED_NOTE not in progress_table(points[:1])
