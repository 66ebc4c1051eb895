"""`legcap import` of five DOT CSV exports, and `legcap inspect` of files and sessions."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, shared_file
from legcap.config import SEGMENTS, load_config
from legcap.errors import UserError
from legcap.formats.session import read_session
from legcap.importers.dot_files import guess_segment, import_dot_files, resolve_mapping

ALLWILLCOME = ("Pelvis_20210820_202113_836.csv", "LFemur_20210820_202113_831.csv",
               "RFemur_20210820_202113_840.csv", "LTibia_20210820_202113_811.csv",
               "RTibia_20210820_202113_825.csv")  # fmt: skip


def legcap(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "legcap", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )


@pytest.fixture(scope="module")
def allwillcome() -> list[Path]:
    return [shared_file(f"data/dot_csv/allwillcome/{name}") for name in ALLWILLCOME]


@pytest.mark.parametrize(
    ("name", "segment"),
    [("Pelvis_2021.csv", "pelvis"), ("LFemur_x.csv", "thigh_left"), ("RTibia_x.csv", "shank_right"),
     ("thigh_right.csv", "thigh_right"), ("upper_leg_left.csv", "thigh_left"),
     ("lower_leg_right.csv", "shank_right"), ("left_shank.csv", "shank_left"), ("bei_D4CA6E.csv", None),
     ("femur.csv", None)],
)  # fmt: skip
def test_segments_are_guessed_from_common_file_names(name, segment):
    assert guess_segment(Path(name)) == segment


def test_an_unguessable_or_doubled_mapping_asks_for_map(tmp_path):
    files = [
        tmp_path / n
        for n in ("Pelvis.csv", "LFemur.csv", "RFemur.csv", "LTibia.csv", "mystery.csv")
    ]
    with pytest.raises(
        UserError, match=r"mystery\.csv: cannot tell which segment.*--map mystery\.csv=SEGMENT"
    ):
        resolve_mapping(files, {})
    mapping = resolve_mapping(files, {"mystery.csv": "shank_right"})
    assert mapping["shank_right"].name == "mystery.csv"
    with pytest.raises(UserError, match="both map to thigh_left"):
        resolve_mapping(files, {"mystery.csv": "thigh_left"})


def test_the_allwillcome_session_imports_with_its_loss_and_shared_clock(allwillcome, tmp_path):
    mapping = resolve_mapping(allwillcome, {})
    assert mapping["thigh_left"].name.startswith("LFemur")
    path = import_dot_files(mapping, tmp_path / "aw", load_config())
    session = read_session(path)
    assert session.config.rate_hz == 60
    thigh = session.read_sensor("thigh_left")
    assert thigh.rows == 195 and thigh.gyr_rad_s is None
    assert session.config.sensors["thigh_left"].device_tag == "zdt"
    assert all(session.config.sensors[s].clock_offset_us == 0 for s in SEGMENTS)  # synced
    from legcap.processing import process_session, read_recordings

    run = process_session(read_recordings(session), session.config)
    assert run.aligned.valid[:, SEGMENTS.index("pelvis")].mean() > 0.95
    assert 0.4 < run.aligned.valid[:, SEGMENTS.index("thigh_left")].mean() < 0.6
    assert np.isfinite(run.q_filtered[run.accepted]).all()


def test_import_on_the_command_line_shows_the_mapping_and_needs_confirmation(allwillcome, tmp_path):
    out = legcap("import", str(tmp_path / "aw"), *map(str, allwillcome))
    assert out.returncode == 2 and "confirm the mapping above with --yes" in out.stderr
    assert "LFemur_20210820_202113_831.csv" in out.stdout and "→ thigh_left" in out.stdout
    assert not (tmp_path / "aw").exists()
    out = legcap(
        "import",
        str(tmp_path / "aw"),
        *map(str, allwillcome),
        "--yes",
        "--mounting",
        "thigh_left=0,0,1,0",
    )
    assert out.returncode == 0, out.stderr
    assert read_session(tmp_path / "aw").config.sensors["thigh_left"].mounting == (
        0.0,
        0.0,
        1.0,
        0.0,
    )


def test_inspect_describes_a_real_export_as_json(allwillcome):
    out = legcap("inspect", str(allwillcome[1]), "--json")
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["producer"] == "dot-app-a" and r["device_tag"] == "zdt" and r["rows"] == 195
    assert r["missing_samples"] == 157 and r["rate_hz"] == 60 and r["bad_lines"] == 0
    assert r["columns"][:2] == ["PacketCounter", "SampleTimeFine"]
    assert sum(n for _, n in r["gaps"]) == 157


def test_inspect_describes_a_session_folder():
    out = legcap("inspect", str(ROOT / "recordings" / "sim_pedalling_60s"), "--json")
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["format"] == "legcap-session/1" and set(r["sensors"]) == set(SEGMENTS)
    pelvis = r["sensors"]["pelvis"]
    assert pelvis["producer"] == "legcap" and pelvis["rows"] + pelvis["missing_samples"] == 3600
    table = legcap("inspect", str(ROOT / "recordings" / "sim_pedalling_60s"))
    assert table.returncode == 0 and "thigh_left" in table.stdout


def test_dot_files_stating_an_impossible_rate_are_one_line_and_no_session(allwillcome, tmp_path):
    """Regression: a header rate outside 1–1000 Hz made a session that could not be opened."""
    copies = []
    for path in allwillcome:
        copy = tmp_path / path.name
        copy.write_bytes(path.read_bytes().replace(b"OutputRate:,60Hz", b"OutputRate:,2000Hz"))
        copies.append(copy)
    with pytest.raises(UserError, match="OutputRate: expected a rate in Hz from 1 to 1000"):
        import_dot_files(resolve_mapping(copies, {}), tmp_path / "aw", load_config())
    assert not (tmp_path / "aw").exists()
