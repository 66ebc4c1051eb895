"""Exports: joint angles/positions as CSV, and an OpenSense orientation file."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

import legcap.export
from conftest import ROOT
from legcap import quaternion as quat
from legcap.calibration import mean_orientation
from legcap.errors import UserError
from legcap.export import ANGLE_COLUMNS, OPENSENSE_LABELS, export, joints_csv, opensense_sto
from legcap.formats.session import read_session
from legcap.kinematics import joint_angles
from legcap.processing import process_session, read_recordings
from legcap.writing import write_chunks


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


@pytest.fixture(scope="module")
def gappy(run):
    """The session's run with gaps an export must show: segment orientations missing for a while
    (NaN positions and angles) or not finite, and sensors with no filtered orientation for a
    while, at the start and across an export block's edge (blocks of 256 ticks below)."""
    _, r = run
    q = r.q_filtered.copy()
    q[5:40, 1] = np.nan  # the left thigh: its knee and ankle, its knee and hip angles
    q[250:270, 0] = np.nan  # the pelvis: everything
    q[300, 3, 1] = np.inf
    Q = r.filtered.Q.copy()
    Q[:7, 2] = np.nan  # before the first orientation: the first one is shown
    Q[500:530, 1] = np.nan  # across the edge at 512: the last one before is held
    return dataclasses.replace(r, q_filtered=q, filtered=dataclasses.replace(r.filtered, Q=Q))


def test_the_streamed_exports_equal_a_row_by_row_formatting_byte_for_byte(
    gappy, tmp_path, monkeypatch
):
    monkeypatch.setattr(legcap.export, "EXPORT_BLOCK_TICKS", 256)  # 1200 ticks: five blocks
    r, N = gappy, gappy.aligned.n_ticks
    angles = joint_angles(r.q_filtered)
    rows = []
    for k in range(N):
        values = [k * r.aligned.period_s, *r.positions_filtered[k].ravel()]
        values += [np.degrees(angles[name][k]) for name in ANGLE_COLUMNS]
        rows.append(",".join(f"{v:.6g}" if np.isfinite(v) else "" for v in values) + "\n")
    csv = export(r, "csv", tmp_path / "j.csv", force=False).read_text()
    assert csv.split("\n", 1)[1] == "".join(rows)
    assert ",," in csv and "nan" not in csv and "inf" not in csv

    standing = slice(10, 150)
    Q = quat.multiply(r.config.headings(), r.filtered.Q)
    for j in range(5):
        last = next(Q[k, j] for k in range(N) if np.all(np.isfinite(Q[k, j])))
        for k in range(N):
            if np.all(np.isfinite(Q[k, j])):
                last = Q[k, j]
            Q[k, j] = last
    first = np.stack([mean_orientation(Q[standing, j]) for j in range(5)])
    Q[0] = first
    rows = []
    for k in range(N):
        cells = [",".join(f"{v:.9f}" for v in Q[k, j]) for j in range(5)]
        rows.append("\t".join([f"{k / (1.0 / r.aligned.period_s):.6f}", *cells]) + "\n")
    sto = export(r, "sto", tmp_path / "o.sto", force=False, standing_ticks=standing).read_text()
    assert sto.splitlines()[5] == "\t".join(["time", *OPENSENSE_LABELS.values()])
    assert sto.split("endheader\n", 1)[1].split("\n", 1)[1] == "".join(rows)


def test_a_refused_export_leaves_the_existing_file_and_no_temporary_file(run, gappy, tmp_path):
    _, r = run
    out, kept = tmp_path / "j.csv", tmp_path / "pelvis.csv"
    out.write_text("keep me")
    kept.write_text("a recording")
    with pytest.raises(UserError, match="already exists"):
        export(r, "csv", out, force=False)
    with pytest.raises(UserError, match="never replaced"):
        export(r, "sto", kept, force=True, keep=[(kept, "a recording of the session")])
    no_orientation = np.full_like(r.filtered.Q, np.nan)
    no_orientation[:, :2] = r.filtered.Q[:, :2]
    broken = dataclasses.replace(r, filtered=dataclasses.replace(r.filtered, Q=no_orientation))
    with pytest.raises(UserError, match="no filtered orientation"):
        export(broken, "sto", out, force=True)
    assert out.read_text() == "keep me" and kept.read_text() == "a recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["j.csv", "pelvis.csv"]


def test_a_failure_while_the_text_is_made_leaves_the_target_as_it_was(tmp_path):
    out = tmp_path / "j.csv"
    out.write_text("keep me")

    def chunks():
        yield "time_s\n" * 100_000  # written to the temporary file already
        raise UserError("export: cannot go on")

    with pytest.raises(UserError, match="cannot go on"):
        write_chunks(out, chunks(), force=True)
    assert out.read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir()] == ["j.csv"]
