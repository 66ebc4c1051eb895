"""The session folder: round trip, DOT-compatible files, refusal to overwrite, clear errors."""

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from legcap.alignment import align
from legcap.config import SEGMENTS, load_config
from legcap.errors import UserError
from legcap.formats.dotcsv import SESSION_COLUMNS
from legcap.formats.session import Reference, SensorSamples, read_session, write_session


def samples(n=120, start_us=4_294_900_000, seed=0, drop=()):
    """n samples at 60 Hz starting near the uint32 wrap, with some ticks dropped."""
    rng = np.random.default_rng(seed)
    t = start_us + np.round(np.arange(n) * 1e6 / 60).astype(np.int64)
    keep = np.ones(n, bool)
    keep[list(drop)] = False
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return SensorSamples(time_us=t[keep], quat=q[keep], gyr_rad_s=rng.normal(size=(n, 3))[keep])


def make_session(tmp_path: Path, name="s1", drop=()) -> tuple[Path, dict]:
    data = {
        seg: samples(seed=i, drop=drop if seg == "thigh_left" else ())
        for i, seg in enumerate(SEGMENTS)
    }
    t = data["pelvis"].time_us
    ref = Reference(
        time_us=t,
        positions={j: np.full((t.size, 3), 0.1 * k) for k, j in enumerate(["knee_left", "knee_right", "ankle_left", "ankle_right"])},
        knee_flexion_deg={"left": np.full(t.size, 45.0), "right": np.full(t.size, 50.0)},
    )  # fmt: skip
    path = write_session(tmp_path / name, load_config(), data, reference=ref)
    return path, data


def test_a_written_session_reads_back_with_its_samples(tmp_path):
    path, data = make_session(tmp_path, drop=(10, 11, 50))
    session = read_session(path)
    assert session.config.rate_hz == 60 and session.reference_file == "reference.csv"
    assert session.recording["state"] == "complete"
    for seg in SEGMENTS:
        rec = session.read_sensor(seg)
        assert rec.producer == "legcap" and rec.column_names == SESSION_COLUMNS
        np.testing.assert_array_equal(rec.time_us, data[seg].time_us)  # unwrapped across 2³²
        np.testing.assert_allclose(rec.quat, data[seg].quat, atol=1e-9)
        np.testing.assert_allclose(rec.gyr_rad_s, data[seg].gyr_rad_s, atol=1e-6 * np.pi / 180)
    thigh = session.read_sensor("thigh_left")
    assert thigh.packet_counter.tolist()[9:12] == [10, 13, 14]  # gaps show as the app shows them
    ref = session.read_reference()
    np.testing.assert_array_equal(ref.time_us, data["pelvis"].time_us)
    assert ref.knee_flexion_deg["right"][0] == 50.0


def test_session_files_follow_the_dot_app_layout_for_other_readers(tmp_path):
    path, data = make_session(tmp_path)
    lines = (path / "pelvis.csv").read_text().splitlines()
    assert lines[0] == "sep=," and lines[7] == "Measurement Mode:,Custom Mode 3"
    assert lines[11] == ",".join(SESSION_COLUMNS)  # the column row on line 12, as in Variant A
    with open(path / "pelvis.csv", newline="") as fh:
        rows = list(csv.reader(fh))[12:]
    assert len(rows) == data["pelvis"].time_us.size and all(len(r) == 9 for r in rows)
    assert max(int(r[1]) for r in rows) < 2**32  # SampleTimeFine stays a uint32, as the DOT sends


def test_an_existing_folder_is_never_overwritten(tmp_path):
    path, _ = make_session(tmp_path)
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    with pytest.raises(UserError, match="already exists"):
        make_session(tmp_path)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before


def test_a_failed_write_leaves_nothing_behind(tmp_path):
    data = {seg: samples(seed=i) for i, seg in enumerate(SEGMENTS)}
    data["shank_right"] = SensorSamples(
        time_us=data["shank_right"].time_us, quat=np.zeros((3, 4)), gyr_rad_s=np.zeros((5, 3))
    )
    with pytest.raises(ValueError):
        write_session(tmp_path / "broken", load_config(), data)
    assert os.listdir(tmp_path) == []


def test_a_plain_file_name_per_sensor_is_accepted_and_absent_keys_take_defaults(tmp_path):
    path, _ = make_session(tmp_path)
    text = "format: legcap-session/1\nrate_hz: 60\nsensors:\n" + "".join(
        f"  {s}: {s}.csv\n" for s in SEGMENTS
    )
    (path / "session.yaml").write_text(text)
    session = read_session(path)
    assert session.config.sensors["pelvis"].mounting == (1.0, 0.0, 0.0, 0.0)
    assert (
        session.config.sensors["pelvis"].clock_offset_us == 0.0 and session.reference_file is None
    )


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("format: legcap-session/1", "format: other/2"), r"format: expected 'legcap-session/1'"),
        (("file: pelvis.csv", "file: gone.csv"), r"sensors\.pelvis\.file: gone\.csv does not exist"),
        (("reference: reference.csv", "reference: nothing.csv"), r"reference: nothing\.csv does not exist in "),
        (("thigh_length_m: {left: 0.45", "thigh_length_m: {left: 0"), r"body\.thigh_length_m\.left: expected a segment length in metres, 0\.05 to 1\.5, got 0"),
        (("events: []", "events: {}"), r"events: expected a list"),
        (("calibrations: []", "calibratoins: []"), r"calibratoins: expected one of the keys"),
        (("calibrations: []",
          "calibrations: [{mounting: {pelvis: [1, 0, 0, 0], thigh_left: [1, 0, 0, 0], "
          "thigh_right: [1, 0, 0, 0], shank_left: [1, 0, 0, 0], shank_right: [1, 0, 0, 0]}, "
          "heading_rad: {pelvis: north}}]"),
         r"calibrations\[0\]\.heading_rad\.pelvis: expected an angle in radians, got 'north'"),
    ],
)  # fmt: skip
def test_a_bad_session_file_names_the_key(tmp_path, edit, message):
    path, _ = make_session(tmp_path)
    text = (path / "session.yaml").read_text()
    assert edit[0] in text
    (path / "session.yaml").write_text(text.replace(*edit))
    with pytest.raises(UserError, match=message):
        read_session(path)


def test_a_folder_without_session_yaml_is_not_a_session(tmp_path):
    with pytest.raises(UserError, match="not a session folder"):
        read_session(tmp_path)


def test_alignment_puts_every_sample_on_its_tick_and_marks_the_gaps(tmp_path):
    path, data = make_session(tmp_path, drop=(10, 11, 50))
    session = read_session(path)
    recs = {seg: session.read_sensor(seg) for seg in SEGMENTS}
    a = align(recs, session.config)
    j = SEGMENTS.index("thigh_left")
    assert a.n_ticks == 120 and a.duplicates.tolist() == [0] * 5
    assert np.flatnonzero(~a.valid[:, j]).tolist() == [10, 11, 50]
    assert a.valid[:, [0, 2, 3, 4]].all()
    np.testing.assert_allclose(a.Z[12, j], data["thigh_left"].quat[10], atol=1e-9)
    # T is the measured interval between consecutive samples, nominal next to a gap
    assert set(np.round(a.T[1:, 0] * 1e6).astype(int)) <= {16666, 16667}
    assert a.T[12, j] == pytest.approx(1 / 60)


def test_the_reference_reads_every_row_and_column_as_written(simulated_session):
    written = np.loadtxt(simulated_session / "reference.csv", delimiter=",", skiprows=1)
    names = (simulated_session / "reference.csv").read_text().split("\n", 1)[0].split(",")
    ref = read_session(simulated_session).read_reference()
    assert ref is not None
    assert ref.time_us.size == written.shape[0]
    for joint, xyz in ref.positions.items():
        for i, axis in enumerate("xyz"):
            assert np.array_equal(xyz[:, i], written[:, names.index(f"{joint}_{axis}")])
    for side, flex in ref.knee_flexion_deg.items():
        assert np.array_equal(flex, written[:, names.index(f"knee_flexion_{side}_deg")])


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda row: row.replace(",", ",x", 1), "a field is not a number"),
        (lambda row: row.rsplit(",", 1)[0], "expected 15 fields, found 14"),
        (lambda row: row + ",", "a field is not a number"),
    ],
    ids=["text", "a field short", "padded"],
)
def test_a_bad_reference_line_far_into_the_file_is_named(simulated_session_copy, edit, message):
    """Regression (issue 15): the reference is parsed in blocks now; a bad line is still refused
    with its line number, wherever it is."""
    path = simulated_session_copy / "reference.csv"
    lines = path.read_text().split("\n")
    k = len(lines) // 2
    lines[k] = edit(lines[k])
    path.write_text("\n".join(lines))
    with pytest.raises(UserError, match=rf"reference\.csv: line {k + 1}: {message}$"):
        read_session(simulated_session_copy).read_reference()
