"""Exports: joint angles/positions as CSV, and an OpenSense orientation file."""

import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from legcap.calibration import mean_orientation
from legcap.errors import UserError
from legcap.export import OPENSENSE_LABELS, export, joints_csv, opensense_sto
from legcap.formats.session import read_session
from legcap.processing import process_session, read_recordings


@pytest.fixture(scope="module")
def run(simulated_session):
    session = read_session(simulated_session)
    return session, process_session(read_recordings(session), session.config)


def test_the_csv_has_a_row_per_tick_with_positions_in_metres_and_angles_in_degrees(run):
    _, r = run
    lines = joints_csv(r).splitlines()
    head = lines[0].split(",")
    assert head[0] == "time_s" and "knee_left_z_m" in head and "knee_flexion_left_deg" in head
    assert len(lines) == 1 + r.aligned.n_ticks
    row = lines[100].split(",")
    z = float(row[head.index("knee_left_z_m")])
    assert z == pytest.approx(r.positions_filtered[99, 2, 2], abs=1e-5)


def test_the_sto_is_what_opensense_reads_with_a_standing_first_row(run):
    _, r = run
    standing = slice(10, 150)
    text = opensense_sto(r, standing)
    lines = text.splitlines()
    assert lines[1] == "DataType=Quaternion" and lines[4] == "endheader"
    assert lines[5].split("\t") == ["time", *OPENSENSE_LABELS.values()]
    assert len(lines) == 6 + r.aligned.n_ticks
    first = np.array([[float(v) for v in cell.split(",")] for cell in lines[6].split("\t")[1:]])
    expected = np.stack([mean_orientation(r.filtered.Q[standing, j]) for j in range(5)])
    np.testing.assert_allclose(first, expected, atol=1e-8)
    assert "nan" not in text  # missing samples hold the last orientation


def test_an_existing_export_is_never_replaced_without_force(run, tmp_path):
    _, r = run
    out = tmp_path / "j.csv"
    export(r, "csv", out, force=False)
    out.write_text("keep me")
    with pytest.raises(UserError, match="already exists"):
        export(r, "csv", out, force=False)
    assert out.read_text() == "keep me"
    export(r, "csv", out, force=True)
    assert out.read_text().startswith("time_s")


def test_legcap_export_writes_beside_the_session_and_says_where(simulated_session_copy):
    session = simulated_session_copy  # the export goes into the session folder
    out = subprocess.run(
        [sys.executable, "-m", "legcap", "export", str(session), "--to", "sto", "--quiet"],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("exports/orientations.sto")
    assert "no calibration" in out.stderr  # the first row is not a standing pose
