"""The session index (legcap.session_index, index.sqlite in the data folder) and the summaries it
holds (legcap.session_summary): numbers against the simulator's truth, broken and in-progress
folders listed as such, an index that is missing, garbage or foreign rebuilt from the folders,
and a changed or removed folder seen by `refresh()`."""

from __future__ import annotations

import json
import math
import os
import shutil
import sqlite3
import stat
from pathlib import Path

import pytest
from sessions_folder import add_broken, add_session, set_recording

from legcap.errors import UserError
from legcap.session_index import INDEX_NAME, SessionIndex
from legcap.session_summary import iso_started, subject_id

FIRST = "2026-01-10_09:30:00_000 UTC"
SECOND = "2026-02-10_09:30:00_000 UTC"


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two simulated sessions (knee 30–100° and 30–110°) summarised once, copied by each test."""
    root = tmp_path_factory.mktemp("data")
    add_session(root, "p1-first", subject="P1", started=FIRST, knee_deg=(30, 100), seed=1)
    add_session(root, "p1-second", subject="P1", started=SECOND, seed=2, side="left")
    add_broken(root)
    SessionIndex(root).refresh()
    return root


@pytest.fixture
def data(template: Path, tmp_path: Path) -> Path:
    root = tmp_path / "data"
    shutil.copytree(template, root)
    return root


def by_name(index: SessionIndex) -> dict[str, object]:
    return {e.name: e for e in index.entries()}


def test_the_summary_matches_the_simulated_knee_range_cadence_and_symmetry(data):
    entries = {e.name: e for e in SessionIndex(data).refresh()}
    for name, (low, high) in (("p1-first", (30, 100)), ("p1-second", (30, 110))):
        e = entries[name]
        assert e.state == "ok" and e.problem == ""
        assert e.subject == "P1" and e.duration_s == pytest.approx(12.0, abs=0.1)
        for side in ("left", "right"):
            assert math.degrees(e.knee_rom_rad[side]) == pytest.approx(high - low, abs=4)
            assert math.degrees(e.knee_peak_rad[side]) == pytest.approx(high, abs=5)
            assert math.degrees(e.hip_peak_rad[side]) == pytest.approx(60, abs=5)
        assert e.cadence_rpm == pytest.approx(60, abs=2)
        assert abs(e.symmetry_index_pct) < 5
    assert entries["p1-second"].affected_side == "left"
    assert entries["p1-first"].started == "2026-01-10T09:30:00Z"


def test_newest_first_subjects_and_a_broken_folder_listed_with_its_reason(data):
    index = SessionIndex(data)
    entries = index.refresh()
    assert [e.name for e in entries] == ["p1-second", "p1-first", "broken"]
    broken = entries[-1]
    assert broken.state == "broken" and "format" in broken.problem and "\n" not in broken.problem
    assert math.isnan(broken.duration_s)
    assert index.subjects() == ["P1"]
    assert [e.name for e in index.entries("P1")] == ["p1-second", "p1-first"]
    assert index.entries("nobody") == []


def test_a_folder_being_recorded_is_listed_as_recording(data):
    rec = add_session(data, "now", subject="P2", started=SECOND, like=data / "sessions/p1-first")
    set_recording(rec, state="in_progress", subject={"id": "P2"})
    e = by_name(SessionIndex(data))  # not yet refreshed: not there
    assert "now" not in e
    listed = {x.name: x for x in SessionIndex(data).refresh()}["now"]
    assert listed.state == "recording" and listed.subject == "P2"
    assert not listed.usable


def test_an_interrupted_recording_is_summarised_from_what_was_kept(data):
    folder = data / "sessions" / "p1-first"
    set_recording(folder, state="interrupted", reason="No space left on device")
    e = {x.name: x for x in SessionIndex(data).refresh()}["p1-first"]
    assert e.state == "interrupted" and "No space left on device" in e.problem
    assert e.usable and math.isfinite(e.knee_rom_rad["left"])


def test_only_changed_folders_are_summarised_again_and_a_removed_one_is_gone(data):
    index = SessionIndex(data)
    calls: list[tuple[int, int]] = []
    index.refresh(lambda done, total: calls.append((done, total)))
    assert calls == []  # nothing changed since the template's refresh
    yaml_file = data / "sessions" / "p1-first" / "session.yaml"
    text = yaml_file.read_text(encoding="utf-8")
    yaml_file.write_text(text.replace("id: P1", "id: P7"), encoding="utf-8")  # same size
    st = yaml_file.stat()
    os.utime(yaml_file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    shutil.rmtree(data / "sessions" / "p1-second")
    entries = {e.name: e for e in index.refresh(lambda d, t: calls.append((d, t)))}
    assert calls == [(1, 1)]
    assert entries["p1-first"].subject == "P7"
    assert "p1-second" not in entries
    assert index.subjects() == ["P7"]


@pytest.mark.parametrize(
    "spoil",
    [
        pytest.param(lambda f: f.unlink(), id="deleted"),
        pytest.param(lambda f: f.write_bytes(b"not a database\n" * 500), id="garbage"),
        pytest.param(lambda f: f.write_bytes(f.read_bytes()[:200]), id="truncated"),
        pytest.param(
            lambda f: sqlite3.connect(f).execute("PRAGMA user_version = 99").connection.commit(),
            id="another-version",
        ),
    ],
)
def test_an_unusable_index_file_is_rebuilt_from_the_folders(data, spoil):
    spoil(data / INDEX_NAME)
    entries = SessionIndex(data).refresh()
    assert sorted(e.name for e in entries) == ["broken", "p1-first", "p1-second"]
    assert {e.name: e.state for e in entries}["p1-first"] == "ok"
    assert stat.S_IMODE((data / INDEX_NAME).stat().st_mode) == 0o600


def test_a_hostile_index_cannot_name_a_folder_outside_the_sessions(data):
    con = sqlite3.connect(data / INDEX_NAME)
    row = con.execute("SELECT entry FROM sessions WHERE name = 'p1-first'").fetchone()
    for name in ("../../etc", "/etc", ".hidden", "a/b"):
        con.execute(
            "INSERT INTO sessions VALUES (?, '', 'P1', '2030-01-01T00:00:00Z', ?)", (name, row[0])
        )
    # A row of ours with an entry that is not (a wrong type): summarised again, not trusted.
    con.execute("UPDATE sessions SET entry = ? WHERE name = 'p1-second'", (json.dumps([1]),))
    con.commit()
    con.close()
    index = SessionIndex(data)
    listed = index.entries()
    assert sorted(e.name for e in listed) == ["broken", "p1-first"]
    assert all(e.path.parent == data / "sessions" for e in listed)
    assert sorted(e.name for e in index.refresh()) == ["broken", "p1-first", "p1-second"]


def test_update_takes_one_folder_of_the_sessions_only(data, tmp_path):
    index = SessionIndex(data)
    assert index.update(data / "sessions" / "p1-first").state == "ok"
    with pytest.raises(UserError, match="not a session folder of the data folder"):
        index.update(tmp_path)


def test_a_data_folder_without_sessions_lists_nothing(tmp_path):
    assert SessionIndex(tmp_path / "new").refresh() == []
    assert stat.S_IMODE((tmp_path / "new").stat().st_mode) == 0o700


@pytest.mark.parametrize(
    ("text", "iso"),
    [
        ("2026-12-17_13:05:00_123 UTC", "2026-12-17T13:05:00Z"),
        ("2026-12-17T14:05:00+01:00", "2026-12-17T13:05:00Z"),
        ("yesterday", ""),
        ("2026-12-17_13:05:00_123 UTC" * 10, ""),
    ],
)
def test_start_times_become_iso_8601_utc(text, iso):
    assert iso_started(text) == iso


@pytest.mark.parametrize("bad", ["", "  ", "a\x1bb", "x" * 10_000, "../x", "a\nb"])
def test_a_hostile_subject_is_refused_in_one_line(bad):
    with pytest.raises(UserError) as err:
        subject_id(bad)
    assert "\n" not in str(err.value) and len(str(err.value)) < 200


def test_a_linked_folder_is_listed_as_broken_not_followed(data, tmp_path):
    (data / "sessions" / "elsewhere").symlink_to(data / "sessions" / "p1-first")
    listed = {e.name: e for e in SessionIndex(data).refresh()}["elsewhere"]
    assert listed.state == "broken" and "symbolic link" in listed.problem


def test_an_index_locked_by_another_process_is_no_error(data, monkeypatch):
    import legcap.session_index as module

    monkeypatch.setattr(module, "TIMEOUT_S", 0.05)
    other = sqlite3.connect(data / INDEX_NAME, isolation_level=None)
    other.execute("BEGIN EXCLUSIVE")  # another process, in the middle of a long write
    try:
        entries = SessionIndex(data).refresh()
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert sorted(e.name for e in entries) == ["broken", "p1-first", "p1-second"]
    assert SessionIndex(data).entries()  # the file itself is still there, still ours
