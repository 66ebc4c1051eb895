"""The DOT CSV reader: every real producer, the quirks a crash or a spreadsheet leaves, the sample
clock (wraps, reboots, stray lines), one-line errors, our own session files and `summarize`.

Expected values for the real files in ../shared/data/dot_csv are pinned below and re-derived in
the test from the file itself with the stdlib csv module (PacketCounter for the app exports, the
100 µs SampleTimeFine ticks for the PC SDK logs), independently of the reader.
"""

from __future__ import annotations

import csv
import json
import math
from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_file
from legcap.errors import UserError
from legcap.formats.dotcsv import (
    REBOOT_BACKSTEP_US,
    SESSION_COLUMNS,
    format_session_rows,
    read_dot_csv,
    session_csv_header,
    summarize,
)
from legcap.stream import WRAP_US

DATA = Path(__file__).parent / "data"
P60 = 16667  # the DOT's clock step at 60 Hz (µs)

# ------------------------------------------------------------------------------------------------
# Helpers: independent reading with the stdlib, Hamilton products, files written to tmp_path
# ------------------------------------------------------------------------------------------------


def stdlib_read(path: Path) -> tuple[list[str], np.ndarray, int]:
    """(column names, the rows with the right field count as floats, rows with another count)."""
    with open(path, encoding="utf-8-sig", newline="") as fh:
        rows = [[c.strip() for c in r] for r in csv.reader(fh)]
    k = next(i for i, r in enumerate(rows) if r and r[0] in ("PacketCounter", "SampleTimeFine"))
    names = rows[k]
    data = [r for r in rows[k + 1 :] if any(r)]
    good = [[float(c) for c in r] for r in data if len(r) == len(names)]
    return names, np.array(good), len(data) - len(good)


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of [w, x, y, z] quaternions, written out."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip


def axis_quat(axis: int, deg: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = math.cos(math.radians(deg) / 2)
    q[1 + axis] = math.sin(math.radians(deg) / 2)
    return q


def same_rotation(q1: np.ndarray, q2: np.ndarray, atol: float) -> bool:
    """Equal up to the quaternion sign, row by row."""
    sign = np.sign(np.sum(q1 * q2, axis=1, keepdims=True))
    return bool(np.allclose(q1 * sign, q2, atol=atol))


def app_file(
    path: Path,
    rows: list[str],
    columns: str = "PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z",
    rate: str = "60Hz",
) -> Path:
    """A Variant A export (column row on line 12, first data row on line 13) with these rows."""
    header = ["sep=,", "DeviceTag:,t", "FirmwareVersion:,2.0.0", "AppVersion:,2021.0",
              "SyncStatus:,Synced", f"OutputRate:,{rate}", "FilterProfile:,General",
              "Measurement Mode:,Sensor fusion Mode - Orientation (Quaternion)",
              "StartTime: ,2021-08-20_20:21:13_829 GMT+8", "© Xsens Technologies B. V. 2005-2021", "",
              columns]  # fmt: skip
    path.write_text("\n".join(header + rows) + "\n", encoding="utf-8")
    return path


def clock_file(path: Path, stf: list[int] | np.ndarray) -> Path:
    """A Variant A export whose rows carry these SampleTimeFine values (identity orientation)."""
    return app_file(path, [f"{i + 1},{int(t)},1,0,0,0" for i, t in enumerate(stf)])


def one_line_error(path: Path) -> str:
    with pytest.raises(UserError) as info:
        read_dot_csv(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    return message


# ------------------------------------------------------------------------------------------------
# The real files in ../shared/data/dot_csv
# ------------------------------------------------------------------------------------------------

#: file → (producer, rows, missing samples, bad lines)
REAL_FILES = {
    "allwillcome/LFemur_20210820_202113_831.csv": ("dot-app-a", 195, 157, 0),
    "allwillcome/LTibia_20210820_202113_811.csv": ("dot-app-a", 381, 0, 0),
    "allwillcome/Pelvis_20210820_202113_836.csv": ("dot-app-a", 382, 0, 0),
    "allwillcome/RFemur_20210820_202113_840.csv": ("dot-app-a", 381, 0, 0),
    "allwillcome/RTibia_20210820_202113_825.csv": ("dot-app-a", 382, 0, 0),
    "allwillcome/bei_D4CA6EF17860_20210830_170505.csv": ("dot-app-recording", 1953, 0, 0),
    "other/LF3_20241209_1137.csv": ("dot-app-b", 1916, 468, 0),
    "other/logfile_D4-22-CD-00-4D-93.csv": ("dot-pc-sdk", 904, 0, 1),
    "other/logfile_D4-22-CD-00-8C-B7.csv": ("dot-pc-sdk", 601, 0, 2),
}


@pytest.mark.parametrize("name", sorted(REAL_FILES))
def test_every_real_export_reads_with_its_producer_rows_time_span_and_missing_count(name):
    path = shared_file(f"data/dot_csv/{name}")
    producer, rows, missing, n_bad = REAL_FILES[name]
    names, table, short_rows = stdlib_read(path)
    stf = table[:, names.index("SampleTimeFine")].astype(np.int64)
    assert np.all(np.diff(stf) > 0)  # no wrap in these files: the span is last − first
    if "PacketCounter" in names:  # app: PacketCounter counts every sample sent
        pc = table[:, 0].astype(np.int64)
        independent_missing = int(pc[-1] - pc[0] + 1 - pc.size)
        span_us = int(stf[-1] - stf[0])
    else:  # PC SDK: 100 µs ticks, 1e4/60 ticks a sample at 60 Hz
        independent_missing = int(np.sum(np.rint(np.diff(stf) / (1e4 / 60)) - 1))
        span_us = int(stf[-1] - stf[0]) * 100
    assert (rows, missing, n_bad) == (table.shape[0], independent_missing, short_rows)

    rec = read_dot_csv(path)
    assert rec.producer == producer
    assert rec.rows == rows and len(rec.bad_lines) == n_bad
    assert rec.time_us[-1] - rec.time_us[0] == span_us
    assert rec.clock_segments == (0,)
    assert rec.missing_samples == missing
    s = summarize(rec)
    assert (s["rows"], s["missing_samples"], s["bad_lines"]) == (rows, missing, n_bad)
    assert s["duration_s"] == pytest.approx(span_us / 1e6, abs=1e-6)
    assert rec.quat is not None and np.allclose(np.linalg.norm(rec.quat, axis=1), 1, atol=1e-3)


def test_the_lfemur_export_has_195_rows_and_157_missing_samples():
    path = shared_file("data/dot_csv/allwillcome/LFemur_20210820_202113_831.csv")
    rec = read_dot_csv(path)
    s = summarize(rec)
    assert json.loads(json.dumps(s)) == s  # plain JSON types only
    assert list(s) == ["producer", "device_tag", "rate_hz", "measured_rate_hz", "rows",
                       "bad_lines", "duration_s", "missing_samples", "gaps", "columns"]  # fmt: skip
    assert s["producer"] == "dot-app-a" and s["device_tag"] == "zdt"
    assert s["rows"] == 195 and s["missing_samples"] == 157 and s["bad_lines"] == 0
    assert s["rate_hz"] == 60.0
    assert s["duration_s"] == pytest.approx(351 * P60 / 1e6)
    assert s["measured_rate_hz"] == pytest.approx(194 / (351 * P60 / 1e6), abs=1e-3)
    assert s["columns"] == ["PacketCounter", "SampleTimeFine", "Quat_W", "Quat_X", "Quat_Y",
                            "Quat_Z", "FreeAcc_X", "FreeAcc_Y", "FreeAcc_Z", "Status"]  # fmt: skip
    # Each gap starts at the first missing PacketCounter (the app counts every sample sent).
    pc = rec.packet_counter
    assert pc is not None
    jumps = np.flatnonzero(np.diff(pc) > 1)
    expected = [[(pc[j] + 1 - pc[0]) * P60 / 1e6, int(pc[j + 1] - pc[j] - 1)] for j in jumps]
    assert len(s["gaps"]) == len(expected) and sum(n for _, n in s["gaps"]) == 157
    for (start, n), (start_ref, n_ref) in zip(s["gaps"], expected, strict=True):
        assert start == pytest.approx(start_ref, abs=1e-6) and n == n_ref
    assert rec.gyr_rad_s is None  # an Extended (Quaternion) export has no gyroscope


def test_the_allwillcome_session_is_synced_and_shares_one_sample_clock():
    recs = {
        n.split("_")[0]: read_dot_csv(shared_file(f"data/dot_csv/{n}"))
        for n in REAL_FILES
        if n.startswith("allwillcome/") and "bei_" not in n
    }
    assert all(r.synced and r.sync_status == "Synced" for r in recs.values())
    assert recs["allwillcome/Pelvis"].time_us[0] == recs["allwillcome/LTibia"].time_us[0]
    assert (recs["allwillcome/LFemur"].time_us[0] - recs["allwillcome/Pelvis"].time_us[0]) == P60


def test_app_metadata_helpers_read_the_variant_a_header():
    rec = read_dot_csv(shared_file("data/dot_csv/allwillcome/LFemur_20210820_202113_831.csv"))
    assert (rec.device_tag, rec.firmware, rec.app_version) == ("zdt", "2.0.0", "2021.0")
    assert rec.measurement_mode == "Sensor fusion Mode - Extended(Quaternion)"
    assert rec.filter_profile == "General" and rec.nominal_rate_hz == 60.0
    assert rec.start_time == "2021-08-20_20:21:13_829 GMT+8"  # key written `StartTime: ,`
    tz8 = timezone(timedelta(hours=8))
    assert rec.start_datetime == datetime(2021, 8, 20, 20, 21, 13, 829000, tzinfo=tz8)
    assert rec.address is None  # real-time exports are named by tag and time


def test_the_pc_sdk_one_line_metadata_and_its_100us_ticks():
    path = shared_file("data/dot_csv/other/logfile_D4-22-CD-00-4D-93.csv")
    rec = read_dot_csv(path)
    assert rec.producer == "dot-pc-sdk" and rec.tick_us == 100 and rec.packet_counter is None
    assert (rec.device_tag, rec.firmware, rec.nominal_rate_hz) == ("Xsens DOT 1", "3.0.0", 60.0)
    assert rec.measurement_mode == "Sensor fusion Mode - Extended (Euler)"
    assert rec.sync_status == "Unknown (Synced/Un-synced)" and rec.synced is None
    assert rec.start_datetime == datetime(2024, 5, 7, 18, 55, 41, 397000)  # no zone: naive
    assert rec.address == "D4:22:CD:00:4D:93"
    steps = np.diff(rec.time_us)
    assert set(np.unique(steps)) == {16600, 16700}  # Δ = 166/167 ticks at 60 Hz
    assert rec.period_us == pytest.approx(P60, abs=1)
    # The log ends with a line holding only a time stamp: skipped and reported.
    assert rec.bad_lines == [(907, "expected 8 fields, found 1")]


def test_the_variant_b_export_has_padded_values_and_comma_space_separators():
    rec = read_dot_csv(shared_file("data/dot_csv/other/LF3_20241209_1137.csv"))
    assert rec.device_tag == "LF-3" and rec.firmware == "2.1.0" and rec.nominal_rate_hz == 60
    assert rec.measurement_mode == "Sensor fusion Mode - Extended (Euler)"
    tz1 = timezone(timedelta(hours=1))
    assert rec.start_datetime == datetime(2024, 12, 9, 11, 37, 39, 631000, tzinfo=tz1)
    assert rec.columns["SampleTimeFine"][0] == 599385919
    assert rec.quat is not None and rec.quat.shape == (1916, 4)


def test_the_recording_export_is_120hz_from_its_samples_and_has_a_gyroscope():
    rec = read_dot_csv(shared_file("data/dot_csv/allwillcome/bei_D4CA6EF17860_20210830_170505.csv"))
    assert rec.producer == "dot-app-recording" and rec.nominal_rate_hz is None
    assert rec.rate_hz == 120.0  # median step 8333 µs → 120.005 Hz, snapped to the DOT rate
    assert rec.packet_counter is not None and rec.packet_counter[0] == 0
    assert rec.address == "D4:CA:6E:F1:78:60" and rec.synced is None
    names, table, _ = stdlib_read(rec.path)
    gyr_deg = table[:, [names.index(c) for c in ("Gyr_X", "Gyr_Y", "Gyr_Z")]]
    assert rec.gyr_rad_s is not None and np.allclose(rec.gyr_rad_s, np.radians(gyr_deg))
    s = summarize(rec)
    assert s["rate_hz"] == 120.0 and s["measured_rate_hz"] == pytest.approx(1e6 / 8333, abs=1e-3)


# ------------------------------------------------------------------------------------------------
# Euler angles → quaternions: the DOT's ZYX (aerospace) convention
# ------------------------------------------------------------------------------------------------


def test_euler_angles_become_the_zyx_quaternion_built_by_hand(tmp_path):
    rng = np.random.default_rng(3)
    angles = np.column_stack(
        [rng.uniform(-180, 180, 40), rng.uniform(-89, 89, 40), rng.uniform(-180, 180, 40)]
    )
    rows = [
        f"{i + 1},{1000 + i * P60},{r:.9f},{p:.9f},{y:.9f}" for i, (r, p, y) in enumerate(angles)
    ]
    path = app_file(
        tmp_path / "euler.csv", rows, "PacketCounter,SampleTimeFine,Euler_X,Euler_Y,Euler_Z"
    )
    rec = read_dot_csv(path)
    # X = roll, Y = pitch, Z = yaw: q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)
    by_hand = np.array(
        [qmul(qmul(axis_quat(2, y), axis_quat(1, p)), axis_quat(0, r)) for r, p, y in angles]
    )
    assert rec.quat is not None and same_rotation(rec.quat, by_hand, 1e-9)
    # …and the DOT manual's quaternion → Euler formulas give the angles back.
    w, x, y, z = rec.quat.T
    roll = np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    pitch = np.degrees(np.arcsin(2 * (w * y - z * x)))
    yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    assert np.allclose(np.column_stack([roll, pitch, yaw]), angles, atol=1e-6)


def test_euler_angles_match_the_quaternions_of_a_real_quaternion_and_euler_log(tmp_path):
    """The PC SDK's QuaternionAndEuler log excerpt (reference §A14, read from ../shared, not
    copied) holds both for each sample: the reader's quaternion from the Euler columns alone must
    match the SDK's own quaternion to its 4-decimal rounding."""
    doc = shared_file("reference/xsens_dot_ble_and_csv.md").read_text(encoding="utf-8")
    block = doc.split("### A14.")[1].split("```")[1].strip().split("\n")
    assert block[1].startswith("SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,Euler_X")
    both = tmp_path / "logfile_both.csv"
    both.write_text("\n".join(block) + "\n", encoding="utf-8")
    euler_only = tmp_path / "logfile_euler.csv"
    cells = [line.split(",") for line in block[1:]]  # the column row, then the samples
    euler_only.write_text(
        "\n".join([block[0]] + [",".join([c[0], *c[5:]]) for c in cells]) + "\n", encoding="utf-8"
    )
    cells = cells[1:]
    assert len(cells) == 13

    quat_rec, euler_rec = read_dot_csv(both), read_dot_csv(euler_only)
    assert quat_rec.producer == euler_rec.producer == "dot-pc-sdk"
    sdk_quat = np.array([[float(v) for v in c[1:5]] for c in cells])
    assert quat_rec.quat is not None and np.array_equal(quat_rec.quat, sdk_quat)  # Quat preferred
    assert euler_rec.quat is not None and same_rotation(euler_rec.quat, sdk_quat, 2e-4)
    assert euler_rec.rate_hz == 20.0 and np.all(np.diff(euler_rec.time_us) == 50_000)


# ------------------------------------------------------------------------------------------------
# Quirks, each with a fixture of its own (tests/data/README.md)
# ------------------------------------------------------------------------------------------------


def test_a_variant_a_file_without_a_trailing_newline_keeps_its_last_row():
    rec = read_dot_csv(DATA / "dot_app_a_no_trailing_newline.csv")
    assert not (DATA / "dot_app_a_no_trailing_newline.csv").read_bytes().endswith(b"\n")
    assert rec.producer == "dot-app-a" and rec.rows == 6 and rec.bad_lines == []
    assert rec.packet_counter is not None and rec.packet_counter[-1] == 7
    assert rec.columns["Status"][-1] == 0 and rec.quat is not None
    assert rec.quat[-1, 0] == 0.988431
    s = summarize(rec)
    assert s["missing_samples"] == 1 and s["gaps"] == [[pytest.approx(3 * P60 / 1e6), 1]]


def test_a_file_padded_with_megabytes_of_blank_lines_keeps_its_rows(tmp_path):
    # The end of the data is found 4 kB at a time; a character-by-character scan took 1.7 s for
    # 10 MB of blanks (measured), a whole-text rstrip copied the file.
    text = (DATA / "dot_app_a_no_trailing_newline.csv").read_text()
    padded = tmp_path / "padded.csv"
    padded.write_text(text + "\n" + " \t\n" * 2_000_000)
    rec = read_dot_csv(padded)
    assert rec.rows == 6 and rec.bad_lines == [] and rec.quat is not None
    assert rec.quat[-1, 0] == 0.988431


def test_variant_b_padding_in_header_and_rows_and_comma_space_separators_are_read():
    rec = read_dot_csv(DATA / "dot_app_b_padded.csv")
    assert rec.producer == "dot-app-b" and rec.rows == 5 and rec.bad_lines == []
    assert rec.device_tag == "fix-B" and rec.filter_profile == "Dynamic" and rec.synced is False
    assert rec.column_names[-1] == "Status" and len(rec.column_names) == 9
    assert rec.columns["Euler_Z"][1] == -170.75 and rec.columns["SampleTimeFine"][0] == 599385919
    assert rec.missing_samples == 1


def test_padding_on_some_rows_only_is_read_too(tmp_path):
    rows = ["1,1000,1,0,0,0", f"2,{1000 + P60},1,0,0,0,,,", f"3,{1000 + 2 * P60},1,0,0,0 , ,"]
    rec = read_dot_csv(app_file(tmp_path / "some.csv", rows))
    assert rec.rows == 3 and rec.bad_lines == []


def test_a_utf8_bom_and_crlf_line_ends_are_read_and_the_clock_wraps_inside_the_file():
    path = DATA / "dot_bom_crlf.csv"
    assert path.read_bytes().startswith(b"\xef\xbb\xbfsep=,\r\n")
    rec = read_dot_csv(path)
    assert rec.producer == "dot-app-a" and rec.device_tag == "fixBOM" and rec.rows == 4
    assert rec.nominal_rate_hz == 30.0 and rec.measurement_mode == "Custom Mode 3"
    assert rec.start_datetime is not None and rec.start_datetime.utcoffset() == timedelta(hours=1)
    assert np.array_equal(np.diff(rec.time_us), [33333] * 3) and rec.time_us[0] == 4294900000
    assert rec.gyr_rad_s is not None and rec.gyr_rad_s[0] == pytest.approx(
        np.radians([10, -5.5, 90])
    )


def test_a_torn_last_line_in_our_session_file_is_skipped_and_counted():
    rec = read_dot_csv(DATA / "legcap_torn_last_line.csv")
    assert rec.producer == "legcap" and rec.rows == 10
    assert rec.bad_lines == [(23, "expected 9 fields, found 2")]
    assert summarize(rec)["bad_lines"] == 1


def test_bad_lines_inside_a_file_are_skipped_with_their_line_and_reason():
    rec = read_dot_csv(DATA / "dot_bad_lines_inside.csv")
    assert rec.bad_lines == [
        (15, "a field is not a number (Quat_X: 'abc')"),
        (17, "expected 6 fields, found 4"),
    ]  # line 19 is blank: layout, not a bad line
    assert rec.rows == 6 and list(rec.packet_counter) == [1, 2, 4, 6, 7, 8]  # type: ignore[arg-type]
    assert rec.missing_samples == 2  # the two skipped samples' ticks


def test_the_pc_sdk_fixture_has_100us_ticks_and_ends_with_a_time_stamp_only_line():
    rec = read_dot_csv(DATA / "dot_pc_sdk_log.csv")
    assert rec.producer == "dot-pc-sdk" and rec.device_tag == "fixSDK" and rec.rows == 6
    assert rec.bad_lines == [(9, "expected 9 fields, found 1")]
    assert rec.time_us[0] == 10926903 * 100 and rec.missing_samples == 1


def test_the_recording_export_fixture_has_no_rate_line_and_counts_from_zero():
    rec = read_dot_csv(DATA / "dot_recording_export.csv")
    assert rec.producer == "dot-app-recording" and rec.rate_hz == 120.0
    assert rec.packet_counter is not None and list(rec.packet_counter) == list(range(6))
    assert rec.gyr_rad_s is not None and rec.quat is not None and rec.quat.shape == (6, 4)


def test_cr_only_line_ends_and_a_latin1_copyright_sign_are_read(tmp_path):
    text = (DATA / "dot_app_a_no_trailing_newline.csv").read_text(encoding="utf-8")
    path = tmp_path / "mac.csv"
    path.write_bytes(text.replace("\n", "\r").encode("latin-1"))  # © as the single byte A9
    rec = read_dot_csv(path)
    assert rec.rows == 6 and rec.device_tag == "fixA" and rec.bad_lines == []


def test_nan_cells_are_missing_values_and_an_all_nan_gyroscope_is_no_gyroscope(tmp_path):
    cols = ",".join(SESSION_COLUMNS)
    rows = [f"{i + 1},{1000 + i * P60},1,0,0,0,nan,nan,nan" for i in range(5)]
    rows[2] = f"3,{1000 + 2 * P60},nan,nan,nan,nan,nan,nan,nan"
    rows[3] = f"4,{1000 + 3 * P60},1,0,0,0,inf,nan,nan"
    rec = read_dot_csv(app_file(tmp_path / "nan.csv", rows, cols))
    assert rec.rows == 4 and rec.gyr_rad_s is None
    assert rec.quat is not None and np.isnan(rec.quat[2]).all()
    assert rec.bad_lines == [(16, "a field is not a finite number (Gyr_X: 'inf')")]


def test_counters_that_are_not_whole_numbers_are_bad_lines(tmp_path):
    rows = [
        "1,1000,1,0,0,0",
        "2,17667.5,1,0,0,0",
        "3,-5,1,0,0,0",
        "4.5,51001,1,0,0,0",
        "5,nan,1,0,0,0",
        "6,84335,1,0,0,0",
    ]
    rec = read_dot_csv(app_file(tmp_path / "c.csv", rows))
    assert rec.rows == 2 and [no for no, _ in rec.bad_lines] == [14, 15, 16, 17]
    assert rec.bad_lines[0][1] == "SampleTimeFine is not a uint32 clock value"
    assert rec.bad_lines[2][1] == "PacketCounter is not a whole number ≥ 0"


def test_bad_lines_are_found_in_every_block_of_a_large_file(tmp_path):
    """The fast path parses blocks of ~256 kB at once: bad lines anywhere, blank lines and a
    torn last line must give the same rows and reasons as reading line by line."""
    n = 12_000  # ~1 MB: several blocks
    t = 5_000_000 + np.arange(n) * P60
    rows = [f"{i + 1},{t[i]},0.5,0.5,0.5,0.5" for i in range(n)]
    broken = {
        17: "17,x,1,0,0,0",
        2999: "3000,1,2",
        6000: "",
        6001: "6002,1.0.0,1,0,0,0",
        11_998: "11999,NaN",
    }
    for i, text in broken.items():
        rows[i] = text
    path = app_file(tmp_path / "big.csv", [*rows, "12001,50"])
    rec = read_dot_csv(path)
    assert [no - 13 for no, _ in rec.bad_lines] == [17, 2999, 6001, 11_998, n]
    assert rec.rows == n - len(broken)
    good = [i for i in range(n) if i not in broken]
    assert np.array_equal(rec.packet_counter, np.array(good) + 1)
    assert rec.missing_samples == len(broken)


# ------------------------------------------------------------------------------------------------
# The sample clock: wraps, reboots, lines out of order, stray lines
# ------------------------------------------------------------------------------------------------


def test_a_clock_wrap_inside_a_file_is_unwrapped_with_its_gap_counted(tmp_path):
    true_us = WRAP_US - 5 * P60 + np.arange(12) * P60
    true_us = np.delete(true_us, [6, 7])  # two samples lost just after the wrap
    rec = read_dot_csv(clock_file(tmp_path / "wrap.csv", true_us % WRAP_US))
    assert np.array_equal(rec.time_us, true_us) and rec.clock_segments == (0,)
    s = summarize(rec)
    assert s["missing_samples"] == 2 and s["gaps"] == [[pytest.approx(6 * P60 / 1e6), 2]]
    assert s["duration_s"] == pytest.approx(11 * P60 / 1e6)


def test_a_pc_sdk_clock_wraps_at_2_32_microseconds_i_e_2_32_over_100_ticks(tmp_path):
    true_us = WRAP_US - 3 * P60 + np.arange(8) * P60
    ticks = (true_us % WRAP_US) // 100
    path = tmp_path / "logfile.csv"
    path.write_text(
        "SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z\n" + "".join(f"{k},1,0,0,0\n" for k in ticks)
    )
    rec = read_dot_csv(path)
    assert rec.producer == "dot-pc-sdk" and rec.clock_segments == (0,)
    assert np.all(np.abs(np.diff(rec.time_us) - P60) < 100)  # to the tick
    assert rec.missing_samples == 0 and rec.rate_hz == 60.0  # no header: from the samples


def test_a_long_backward_jump_is_a_reboot_that_starts_a_new_clock_segment(tmp_path):
    before = 500_000_000 + np.arange(10) * P60
    after = 2_000 + np.delete(np.arange(12), [4]) * P60  # one sample lost after the reboot
    rec = read_dot_csv(clock_file(tmp_path / "reboot.csv", np.concatenate([before, after])))
    assert rec.clock_segments == (0, 10) and rec.bad_lines == []
    assert np.array_equal(rec.time_us[:10], before)
    assert rec.time_us[10] == rec.time_us[9] + P60  # the reboot's duration is unknown
    assert np.array_equal(rec.time_us[10:] - rec.time_us[10], after - after[0])
    s = summarize(rec)
    assert s["missing_samples"] == 1 and s["rows"] == 21
    assert s["gaps"] == [[pytest.approx((10 + 4) * P60 / 1e6), 1]]
    assert s["duration_s"] == pytest.approx((9 + 1 + 11) * P60 / 1e6)


def test_a_short_backward_step_is_a_line_out_of_order_dropped_as_a_bad_line(tmp_path):
    stf = 1_000_000 + np.array([0, 1, 3, 2, 4, 5]) * P60
    rec = read_dot_csv(clock_file(tmp_path / "order.csv", stf))
    assert rec.clock_segments == (0,) and rec.rows == 5
    assert rec.bad_lines == [(16, "sample clock went back 16.7 ms (out of order)")]
    assert rec.missing_samples == 1  # tick 2 was dropped


def test_one_stray_line_far_back_or_far_ahead_is_dropped_not_a_reboot(tmp_path):
    t = 900_000_000 + np.arange(10) * P60
    low, high = t.copy(), t.copy()
    low[4] = 123_456  # a far-back value the clock comes straight back from
    high[4] = t[4] + 600_000_000  # ten minutes ahead, then back
    for name, stf in (("low", low), ("high", high)):
        rec = read_dot_csv(clock_file(tmp_path / f"{name}.csv", stf))
        assert rec.clock_segments == (0,), name
        assert [no for no, _ in rec.bad_lines] == [17], name
        assert "for one line" in rec.bad_lines[0][1]
        assert rec.rows == 9 and rec.missing_samples == 1


def test_the_reboot_tolerance_is_one_second(tmp_path):
    assert REBOOT_BACKSTEP_US == 1_000_000
    t = 900_000_000 + np.arange(4) * P60
    stf = [*t, t[-1] - 1_500_000, t[-1] - 1_500_000 + P60]
    rec = read_dot_csv(clock_file(tmp_path / "r.csv", stf))
    assert rec.clock_segments == (0, 4) and rec.bad_lines == []


# ------------------------------------------------------------------------------------------------
# One-line errors naming the file and the line
# ------------------------------------------------------------------------------------------------


def test_a_file_that_is_not_a_dot_export_is_one_error_naming_line_1(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("hello,world\n1,2\n")
    message = one_line_error(path)
    assert "not a DOT export" in message and "line 1 reads 'hello,world'" in message


def test_an_empty_file_and_a_binary_file_are_one_error_each(tmp_path):
    (tmp_path / "empty.csv").write_text("  \n\n")
    assert "line 1: empty file" in one_line_error(tmp_path / "empty.csv")
    (tmp_path / "bin.csv").write_bytes(b"\x00\x01\xff\xfe" * 100)
    assert "not a text file" in one_line_error(tmp_path / "bin.csv")


def test_a_file_with_no_rows_names_its_column_row(tmp_path):
    assert "line 12: no data rows" in one_line_error(app_file(tmp_path / "x.csv", []))


def test_an_unknown_duplicated_or_incomplete_column_row_names_its_line(tmp_path):
    cases = {
        "PacketCounter,SampleTimeFine,Quat_W,Foo": "line 12: unknown column 'Foo'",
        "PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y,Quat_Z,Quat_W": "line 12: column 'Quat_W' appears twice",
        "PacketCounter,SampleTimeFine,Quat_W,Quat_X,Quat_Y": "line 12: Quat_W without Quat_Z",
        "PacketCounter,Quat_W,Quat_X,Quat_Y,Quat_Z": "line 12: no SampleTimeFine column",
    }
    for i, (columns, expected) in enumerate(cases.items()):
        assert expected in one_line_error(app_file(tmp_path / f"{i}.csv", ["1,2,3,4,5"], columns))


def test_non_numeric_cells_everywhere_are_one_error_naming_the_first_data_line(tmp_path):
    path = app_file(tmp_path / "x.csv", ["a,b,c,d,e,f", "g,h,i,j,k,l"])
    assert "line 13: a field is not a number" in one_line_error(path)
    assert "no readable data rows" in one_line_error(path)


def test_a_semicolon_separator_is_one_error(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("sep=;\nPacketCounter;SampleTimeFine\n1;2\n")
    assert "line 1: separator ';' is not supported" in one_line_error(path)


def test_a_missing_file_is_one_error(tmp_path):
    assert "cannot read" in one_line_error(tmp_path / "absent.csv")


# ------------------------------------------------------------------------------------------------
# Our own session files
# ------------------------------------------------------------------------------------------------


def test_our_session_files_read_back_as_producer_legcap_with_every_value(tmp_path):
    rng = np.random.default_rng(5)
    n = 500
    t = (WRAP_US - 200 * P60) + np.delete(np.arange(n + 3), [50, 51, 300]) * P60  # wraps; 3 lost
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gyr = rng.normal(scale=3.0, size=(n, 3))
    pc = 1 + np.round((t - t[0]) * 60 / 1e6).astype(np.int64)
    path = tmp_path / "pelvis.csv"
    path.write_text(
        session_csv_header("pelvis", 60, "2025-03-04_05:06:07_089 UTC")
        + format_session_rows(pc, t, q, gyr)
    )
    rec = read_dot_csv(path)
    assert rec.producer == "legcap" and rec.bad_lines == [] and rec.rows == n
    assert rec.column_names == SESSION_COLUMNS
    assert np.array_equal(rec.time_us, t) and np.array_equal(rec.packet_counter, pc)
    assert np.allclose(rec.quat, q, atol=1e-9) and np.allclose(rec.gyr_rad_s, gyr, atol=1e-7)
    assert (rec.device_tag, rec.measurement_mode, rec.synced) == ("pelvis", "Custom Mode 3", True)
    assert rec.start_datetime == datetime(2025, 3, 4, 5, 6, 7, 89000, tzinfo=UTC)
    s = summarize(rec)
    assert s["rate_hz"] == 60.0 and s["missing_samples"] == 3
    assert [n for _, n in s["gaps"]] == [2, 1]
