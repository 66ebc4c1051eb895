"""The DOT BLE protocol modules (legcap.ble.gatt, .measurement, .configuration, .messages)
against the reference, docs/dot_protocol.md.

The byte vectors below are copied from the reference (§2.5 real notifications, §3.5 spec
messages).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

import dot_codec
from legcap.ble import configuration, gatt, measurement, messages
from legcap.ble.gatt import PayloadError
from legcap.ble.measurement import PayloadMode

# -- UUIDs and scanning ----------------------------------------------------------------------


def test_dot_uuid_is_the_lower_case_128_bit_uuid_on_the_dot_base():
    assert gatt.dot_uuid(0x2003) == "15172003-4947-11e9-8646-d663bd873d93"


GATT_TABLE = [  # §1: constant, short id
    ("CONFIGURATION_SERVICE", 0x1000),
    ("DEVICE_INFO", 0x1001),
    ("DEVICE_CONTROL", 0x1002),
    ("DEVICE_REPORT", 0x1004),
    ("MEASUREMENT_SERVICE", 0x2000),
    ("MEASUREMENT_CONTROL", 0x2001),
    ("LONG_PAYLOAD", 0x2002),
    ("MEDIUM_PAYLOAD", 0x2003),
    ("SHORT_PAYLOAD", 0x2004),
    ("MAGNETIC_FIELD_MAPPER", 0x2005),
    ("ORIENTATION_RESET_CONTROL", 0x2006),
    ("ORIENTATION_RESET_STATUS", 0x2007),
    ("ORIENTATION_RESET_DATA", 0x2008),
    ("BATTERY_SERVICE", 0x3000),
    ("BATTERY", 0x3001),
    ("DFU_SERVICE", 0x4000),
    ("MESSAGE_SERVICE", 0x7000),
    ("MESSAGE_CONTROL", 0x7001),
    ("MESSAGE_ACK", 0x7002),
    ("MESSAGE_NOTIFICATION", 0x7003),
]


@pytest.mark.parametrize(("name", "short"), GATT_TABLE)
def test_every_service_and_characteristic_of_the_gatt_table_has_its_uuid(name, short):
    assert getattr(gatt, name) == f"1517{short:04x}-4947-11e9-8646-d663bd873d93"


@pytest.mark.parametrize(
    ("name", "size"),
    [
        ("DEVICE_INFO", 34),
        ("DEVICE_CONTROL", 32),
        ("DEVICE_REPORT", 36),
        ("MEASUREMENT_CONTROL", 3),
        ("LONG_PAYLOAD", 63),
        ("MEDIUM_PAYLOAD", 40),
        ("SHORT_PAYLOAD", 20),
        ("ORIENTATION_RESET_CONTROL", 2),
        ("ORIENTATION_RESET_STATUS", 1),
        ("BATTERY", 2),
        ("MESSAGE_CONTROL", 160),
    ],
)
def test_characteristic_sizes_are_those_of_the_gatt_table(name, size):
    assert gatt.CHARACTERISTIC_SIZES[getattr(gatt, name)] == size


@pytest.mark.parametrize("bad", [-1, 0x10000, 1.0, "2003"])
def test_dot_uuid_rejects_anything_but_a_16_bit_int(bad):
    with pytest.raises(ValueError):
        gatt.dot_uuid(bad)


@pytest.mark.parametrize(
    ("name", "ids", "expected"),
    [
        ("Xsens DOT", [], True),
        ("Movella DOT", [], True),
        ("xsens dot", [], True),
        ("MOVELLA DOT pelvis", [], True),
        (None, [2182], True),
        ("", [76, 2182], True),
        ("Some Watch", [2182], True),
        ("Some Watch", [76], False),
        (None, [], False),
        ("Xsens", [0x0887], False),
    ],
)
def test_a_dot_is_recognised_by_its_name_in_any_case_or_manufacturer_id_2182(name, ids, expected):
    assert gatt.MANUFACTURER_ID == 2182 == 0x0886
    assert gatt.is_dot_advertisement(name, ids) is expected


def test_advertisements_are_never_matched_by_mac_prefix():
    # D4:22:CD / D4:CA:6E are both DOT prefixes, but the name and company id decide alone.
    assert not gatt.is_dot_advertisement("D4:22:CD:00:4D:93", [])
    assert not gatt.is_dot_advertisement("D4-CA-6E-F1-78-60", iter(()))


# -- Payload modes and layouts ---------------------------------------------------------------


def test_payload_mode_ids_are_the_spec_values():
    assert {m.name: m.value for m in PayloadMode} == {
        "HIGH_FIDELITY_WITH_MAG": 1,
        "EXTENDED_QUATERNION": 2,
        "COMPLETE_QUATERNION": 3,
        "ORIENTATION_EULER": 4,
        "ORIENTATION_QUATERNION": 5,
        "FREE_ACCELERATION": 6,
        "EXTENDED_EULER": 7,
        "COMPLETE_EULER": 16,
        "HIGH_FIDELITY": 17,
        "DELTA_QUANTITIES_WITH_MAG": 18,
        "DELTA_QUANTITIES": 19,
        "RATE_QUANTITIES_WITH_MAG": 20,
        "RATE_QUANTITIES": 21,
        "CUSTOM_MODE_1": 22,
        "CUSTOM_MODE_2": 23,
        "CUSTOM_MODE_3": 24,
        "CUSTOM_MODE_4": 25,
        "CUSTOM_MODE_5": 26,
    }


S, M, L = gatt.SHORT_PAYLOAD, gatt.MEDIUM_PAYLOAD, gatt.LONG_PAYLOAD
LAYOUT_TABLE = [  # §2.2 characteristic and data size, §2.3 struct format
    (PayloadMode.EXTENDED_QUATERNION, M, 36, "<I4f3fHBB"),
    (PayloadMode.COMPLETE_QUATERNION, M, 32, "<I4f3f"),
    (PayloadMode.ORIENTATION_EULER, S, 16, "<I3f"),
    (PayloadMode.ORIENTATION_QUATERNION, S, 20, "<I4f"),
    (PayloadMode.FREE_ACCELERATION, S, 16, "<I3f"),
    (PayloadMode.EXTENDED_EULER, M, 32, "<I3f3fHBB"),
    (PayloadMode.COMPLETE_EULER, M, 28, "<I3f3f"),
    (PayloadMode.DELTA_QUANTITIES_WITH_MAG, M, 38, "<I4f3f3h"),
    (PayloadMode.DELTA_QUANTITIES, M, 32, "<I4f3f"),
    (PayloadMode.RATE_QUANTITIES_WITH_MAG, M, 34, "<I3f3f3h"),
    (PayloadMode.RATE_QUANTITIES, M, 28, "<I3f3f"),
    (PayloadMode.CUSTOM_MODE_1, M, 40, "<I3f3f3f"),
    (PayloadMode.CUSTOM_MODE_2, M, 34, "<I3f3f3h"),
    (PayloadMode.CUSTOM_MODE_3, M, 32, "<I4f3f"),
    (PayloadMode.CUSTOM_MODE_5, L, 44, "<I4f3f3f"),
]


@pytest.mark.parametrize(("mode", "char", "size", "fmt"), LAYOUT_TABLE)
def test_each_public_mode_has_the_spec_characteristic_size_and_struct_format(mode, char, size, fmt):
    layout = measurement.PAYLOAD_LAYOUTS[mode]
    assert (layout.characteristic, layout.data_size, layout.struct_format) == (char, size, fmt)
    assert struct.calcsize(fmt) == size
    assert size <= layout.characteristic_size
    assert measurement.payload_characteristic(mode) == char


def test_the_layout_table_covers_exactly_the_public_modes_and_sdk_only_ones_are_listed_apart():
    assert set(measurement.PAYLOAD_LAYOUTS) == {row[0] for row in LAYOUT_TABLE}
    assert dict(measurement.SDK_ONLY_PAYLOADS) == {
        PayloadMode.HIGH_FIDELITY_WITH_MAG: (M, 35),
        PayloadMode.HIGH_FIDELITY: (M, 29),
        PayloadMode.CUSTOM_MODE_4: (L, 51),
    }
    assert measurement.payload_characteristic(PayloadMode.CUSTOM_MODE_4) == L


def test_custom_mode_3_is_quaternion_then_gyroscope_on_the_medium_characteristic():
    layout = measurement.PAYLOAD_LAYOUTS[PayloadMode.CUSTOM_MODE_3]
    assert PayloadMode.CUSTOM_MODE_3 == 24 == 0x18
    assert layout.fields == ("quat", "gyr_deg_s")
    assert layout.characteristic == gatt.dot_uuid(0x2003)


# -- Real notifications (§2.5) ---------------------------------------------------------------

REAL_VECTORS = [
    (
        PayloadMode.FREE_ACCELERATION,
        "d8 05 22 44 af 96 40 40 6b 2a a7 40 5a dd 14 c0 00 00 00 00",
        1143080408,
        {"free_acc": (3.009197, 5.223928, -2.3260102)},
    ),
    (
        PayloadMode.FREE_ACCELERATION,
        "f3 46 22 44 0d a5 3c 40 9c 13 a6 40 f0 10 09 c0 00 00 00 00",
        1143097075,
        {"free_acc": (2.947574, 5.1898937, -2.1416588)},
    ),
    (
        PayloadMode.ORIENTATION_EULER,
        "d893decb0a3509c146500842ea43853e00000000",
        3420361688,
        {"euler_deg": (-8.575449, 34.078392, 0.260284)},
    ),
    (
        PayloadMode.CUSTOM_MODE_1,
        "526bea567cc32c4128fdca41f87912be62528c40e301e9bf9b199ebfb5c4bdbe8a5f7cbe6725de3c",
        1458203474,
        {
            "euler_deg": (10.797726, 25.373611, -0.143043),
            "free_acc": (4.385056, -1.820370, -1.235156),
            "gyr_deg_s": (-0.370641, -0.246458, 0.027117),
        },
    ),
]


@pytest.mark.parametrize(("mode", "hexbytes", "ts", "expected"), REAL_VECTORS)
def test_real_notifications_decode_to_the_published_values(mode, hexbytes, ts, expected):
    sample = measurement.parse_measurement(mode, bytes.fromhex(hexbytes))
    assert sample.timestamp_us == ts
    for name, values in expected.items():
        np.testing.assert_allclose(getattr(sample, name), values, rtol=0, atol=1e-6)
    absent = set(measurement.PAYLOAD_LAYOUTS[mode].fields) ^ {
        "quat", "euler_deg", "free_acc", "acc", "gyr_deg_s", "mag", "dq", "dv", "status", "clip_acc", "clip_gyr",
    }  # fmt: skip
    assert all(getattr(sample, name) is None for name in absent)


def test_two_consecutive_real_free_acceleration_notifications_are_one_60_hz_period_apart():
    a, b = (measurement.parse_measurement(m, bytes.fromhex(h)) for m, h, _, _ in REAL_VECTORS[:2])
    assert b.timestamp_us - a.timestamp_us == 16667


def test_bleak_delivers_bytearrays_and_memoryviews_which_parse_like_bytes():
    mode, hexbytes, _, _ = REAL_VECTORS[3]
    raw = bytes.fromhex(hexbytes)
    for data in (bytearray(raw), memoryview(raw)):
        assert measurement.parse_measurement(mode, data) == measurement.parse_measurement(mode, raw)


# -- Padding and rejections ------------------------------------------------------------------


def _sample_for(mode: PayloadMode, seed: int = 0) -> measurement.MeasurementSample:
    """A sample with every field of ``mode``, exactly representable in the payload."""
    rng = np.random.default_rng(seed + int(mode))
    f32 = lambda n: tuple(float(v) for v in rng.normal(size=n).astype(np.float32))  # noqa: E731
    values = {
        "quat": f32(4),
        "euler_deg": f32(3),
        "free_acc": f32(3),
        "acc": f32(3),
        "gyr_deg_s": f32(3),
        "mag": tuple(int(v) / 4096 for v in rng.integers(-32768, 32768, 3)),
        "dq": f32(4),
        "dv": f32(3),
        "status": int(rng.integers(0, 0x400)),
        "clip_acc": int(rng.integers(0, 256)),
        "clip_gyr": int(rng.integers(0, 256)),
    }
    fields = measurement.PAYLOAD_LAYOUTS[mode].fields
    return measurement.MeasurementSample(
        int(rng.integers(0, 2**32)), **{k: v for k, v in values.items() if k in fields}
    )


@pytest.mark.parametrize("mode", [row[0] for row in LAYOUT_TABLE])
def test_every_public_mode_round_trips_through_its_zero_padded_notification(mode):
    sample = _sample_for(mode)
    data = measurement.encode_measurement(mode, sample)
    layout = measurement.PAYLOAD_LAYOUTS[mode]
    assert len(data) == layout.characteristic_size
    assert data[layout.data_size :] == bytes(layout.characteristic_size - layout.data_size)
    assert measurement.parse_measurement(mode, data) == sample


@pytest.mark.parametrize("mode", [row[0] for row in LAYOUT_TABLE])
def test_a_notification_with_only_the_data_bytes_decodes_like_the_padded_one(mode):
    data = measurement.encode_measurement(mode, _sample_for(mode))
    size = measurement.PAYLOAD_LAYOUTS[mode].data_size
    assert measurement.parse_measurement(mode, data[:size]) == measurement.parse_measurement(
        mode, data
    )
    assert measurement.parse_measurement(mode, data[: size + 1]) == measurement.parse_measurement(
        mode, data
    )


def test_a_notification_shorter_than_the_data_is_rejected_as_too_short():
    data = measurement.encode_custom_mode_3(1, (1, 0, 0, 0), (0, 0, 0))
    with pytest.raises(PayloadError) as e:
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data[:31])
    assert e.value.reason == "too short"
    # a short-characteristic (20 B) notification is no custom mode 3 either (bluepy truncation)
    with pytest.raises(PayloadError, match="too short"):
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data[:20])
    with pytest.raises(PayloadError, match="too short"):
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, b"")


def test_a_notification_longer_than_its_characteristic_is_rejected_as_too_long():
    data = measurement.encode_custom_mode_3(1, (1, 0, 0, 0), (0, 0, 0))
    with pytest.raises(PayloadError) as e:
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data + b"\x00")
    assert e.value.reason == "too long"
    with pytest.raises(PayloadError, match="too long"):  # a 63-byte long-payload notification
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data.ljust(63, b"\x00"))
    with pytest.raises(PayloadError, match="too long"):
        measurement.parse_measurement(PayloadMode.FREE_ACCELERATION, bytes(21))


def test_non_zero_padding_is_rejected():
    data = bytearray(measurement.encode_custom_mode_3(1, (1, 0, 0, 0), (0, 0, 0)))
    data[39] = 1
    with pytest.raises(PayloadError) as e:
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data)
    assert e.value.reason == "non-zero padding"


def test_another_modes_notification_on_the_same_characteristic_is_rejected_by_its_padding():
    # The real custom mode 1 vector fills all 40 bytes; read as custom mode 3 its bytes 32..39
    # (gyr y, z of mode 1) are not zero, so a mode mismatch is caught instead of decoded.
    custom_1 = bytes.fromhex(REAL_VECTORS[3][1])
    with pytest.raises(PayloadError, match="non-zero padding"):
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, custom_1)


@pytest.mark.parametrize("data", ["d8052244", 12345, None, [0] * 40, np.zeros(40, np.uint8)])
def test_data_that_is_not_bytes_like_is_a_type_error(data):
    with pytest.raises(TypeError):
        measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data)


@pytest.mark.parametrize("mode", [1, 17, 25, 0, 8, 15, 27])
def test_sdk_only_and_unknown_modes_cannot_be_parsed(mode):
    with pytest.raises(ValueError) as e:
        measurement.parse_measurement(mode, bytes(40))
    assert not isinstance(e.value, PayloadError)  # our mistake, not a bad notification


def test_payload_error_is_a_value_error_with_a_countable_reason_and_a_detail():
    e = PayloadError("too short", "20 < 32 bytes")
    assert isinstance(e, ValueError)
    assert (e.reason, e.detail, str(e)) == (
        "too short",
        "20 < 32 bytes",
        "too short: 20 < 32 bytes",
    )
    assert str(PayloadError("bad checksum")) == "bad checksum"


# -- Field encodings -------------------------------------------------------------------------


def test_magnetic_field_is_int16_fixed_point_divided_by_4096():
    data = struct.pack("<I3f3f3h", 7, 0, 0, 0, 0, 0, 0, 4096, -32768, 1)
    s = measurement.parse_measurement(PayloadMode.CUSTOM_MODE_2, data)
    assert s.mag == (1.0, -8.0, 1 / 4096)


def test_status_is_the_ble_uint16_bitmask_and_clip_counts_are_unsigned():
    status = (
        measurement.StatusFlag.CLIP_ACC_X
        | measurement.StatusFlag.CLIP_MAG_Z
        | measurement.StatusFlag.MAG_IS_NEW
    )
    data = struct.pack("<I4f3fHBB", 1, 1, 0, 0, 0, 0, 0, 0, status, 200, 3)
    s = measurement.parse_measurement(PayloadMode.EXTENDED_QUATERNION, data)
    assert (s.status, s.clip_acc, s.clip_gyr) == (0x0301, 200, 3)
    assert (
        measurement.status_to_logging_file(s.status) == 0x00010100
    )  # ClipAccX, ClipMagZ; no MagIsNew


def test_gyr_rad_s_converts_the_dots_degrees_per_second():
    s = measurement.MeasurementSample(0, gyr_deg_s=(180.0, -90.0, 0.0))
    assert s.gyr_rad_s == pytest.approx((math.pi, -math.pi / 2, 0.0))
    assert measurement.MeasurementSample(0, quat=(1.0, 0.0, 0.0, 0.0)).gyr_rad_s is None


# -- Custom mode 3 encoder -------------------------------------------------------------------


def test_custom_mode_3_encoder_writes_the_documented_byte_layout():
    q, g = (0.5, -0.5, 0.5, -0.5), (1.5, -250.25, 2000.0)
    data = measurement.encode_custom_mode_3(123456789, q, g)
    assert len(data) == 40
    assert data[:4] == (123456789).to_bytes(4, "little")
    assert struct.unpack("<4f", data[4:20]) == q
    assert struct.unpack("<3f", data[20:32]) == g
    assert data[32:] == bytes(8)


def test_custom_mode_3_round_trips_to_float32_precision():
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        g = rng.normal(scale=300, size=3)
        ts = int(rng.integers(0, 2**32))
        s = measurement.parse_measurement(
            PayloadMode.CUSTOM_MODE_3, measurement.encode_custom_mode_3(ts, q, g)
        )
        assert s.timestamp_us == ts
        np.testing.assert_allclose(s.quat, q, rtol=0, atol=1e-7)
        np.testing.assert_allclose(s.gyr_deg_s, g, rtol=2**-23)
        assert s.euler_deg is s.free_acc is s.acc is s.mag is s.status is None


@pytest.mark.parametrize(
    ("ts", "sent"), [(2**32 - 1, 2**32 - 1), (2**32, 0), (2**32 + 5, 5), (3 * 2**32 + 7, 7), (-1, 2**32 - 1)]
)  # fmt: skip
def test_the_timestamp_wraps_modulo_2_32_like_the_sensor_clock(ts, sent):
    data = measurement.encode_custom_mode_3(ts, (1, 0, 0, 0), (0, 0, 0))
    assert measurement.parse_measurement(PayloadMode.CUSTOM_MODE_3, data).timestamp_us == sent


def test_custom_mode_3_encoder_rejects_vectors_of_the_wrong_size():
    with pytest.raises(ValueError, match="quat"):
        measurement.encode_custom_mode_3(0, (1, 0, 0), (0, 0, 0))
    with pytest.raises(ValueError, match="gyr"):
        measurement.encode_custom_mode_3(0, (1, 0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError, match="gyr"):
        measurement.encode_custom_mode_3(0, (1, 0, 0, 0), 5.0)


def test_encoding_a_mode_whose_field_the_sample_lacks_is_an_error():
    with pytest.raises(ValueError, match="free_acc"):
        measurement.encode_measurement(PayloadMode.COMPLETE_QUATERNION, measurement.MeasurementSample(0, quat=(1, 0, 0, 0)))  # fmt: skip
    with pytest.raises(ValueError, match="mag"):
        s = measurement.MeasurementSample(0, acc=(0, 0, 0), gyr_deg_s=(0, 0, 0), mag=(9.0, 0, 0))
        measurement.encode_measurement(PayloadMode.RATE_QUANTITIES_WITH_MAG, s)


# -- Measurement control and heading reset ---------------------------------------------------


@pytest.mark.parametrize(
    ("mode", "expected"),
    [
        (PayloadMode.CUSTOM_MODE_3, "01 01 18"),
        (PayloadMode.CUSTOM_MODE_5, "01 01 1a"),
        (PayloadMode.EXTENDED_QUATERNION, "01 01 02"),
        (PayloadMode.FREE_ACCELERATION, "01 01 06"),
    ],
)
def test_start_measurement_writes_type_1_action_1_and_the_mode(mode, expected):
    assert measurement.start_measurement(mode) == bytes.fromhex(expected)


def test_stop_measurement_writes_action_0_and_defaults_to_custom_mode_3():
    assert measurement.stop_measurement() == bytes.fromhex("01 00 18")
    assert measurement.stop_measurement(PayloadMode.FREE_ACCELERATION) == bytes.fromhex("01 00 06")
    with pytest.raises(ValueError):
        measurement.start_measurement(8)


def test_measurement_control_reads_back_state_and_mode():
    c = measurement.parse_measurement_control(
        measurement.start_measurement(PayloadMode.CUSTOM_MODE_3)
    )
    assert (c.measuring, c.mode) == (True, PayloadMode.CUSTOM_MODE_3)
    assert not measurement.parse_measurement_control(b"\x01\x00\x18").measuring
    assert dot_codec.encode_measurement_control(False, 24) == b"\x01\x00\x18"
    for bad, reason in [(b"\x01\x01", "bad length"), (b"\x02\x01\x18", "bad type"), (b"\x01\x02\x18", "bad action")]:  # fmt: skip
        with pytest.raises(PayloadError) as e:
            measurement.parse_measurement_control(bad)
        assert e.value.reason == reason


def test_heading_reset_and_revert_are_the_documented_uint16_commands():
    assert measurement.heading_reset() == b"\x01\x00"
    assert measurement.heading_revert() == b"\x07\x00"


def test_orientation_reset_state_and_status_parse():
    H = measurement.HeadingStatus
    assert measurement.parse_orientation_reset_control(b"\x01\x00") is H.HEADING
    assert measurement.parse_orientation_reset_control(b"\x07\x00") is H.DEFAULT_ALIGNMENT
    assert measurement.parse_orientation_reset_control(measurement.encode_orientation_reset_control(H.NONE)) is H.NONE  # fmt: skip
    with pytest.raises(PayloadError):
        measurement.parse_orientation_reset_control(b"\x02\x00")
    assert measurement.parse_orientation_reset_status(b"\x01") is True
    assert (
        measurement.parse_orientation_reset_status(
            measurement.encode_orientation_reset_status(False)
        )
        is False
    )
    with pytest.raises(PayloadError):
        measurement.parse_orientation_reset_status(b"\x01\x00")


# -- Device Control --------------------------------------------------------------------------


def _current_control(**changes) -> bytes:
    return configuration.encode_device_control(tag="pelvis", **changes)


@pytest.mark.parametrize("rate", [1, 4, 10, 12, 15, 20, 30, 60])
def test_output_rate_write_is_32_bytes_with_visit_bit_0x10_and_the_rate_little_endian(rate):
    current = _current_control()
    write = configuration.device_control_write(current, output_rate_hz=rate)
    assert len(write) == 32
    assert write[0] == 0x10
    assert write[24:26] == struct.pack("<H", rate)
    assert write[1:24] == current[1:24] and write[26:] == current[26:]  # read-modify-write


def test_output_rate_write_of_30_hz_matches_the_reference_recipe_on_a_zeroed_buffer():
    expected = bytearray(32)
    expected[0] = 0x10
    expected[24:26] = struct.pack("<H", 30)
    assert configuration.device_control_write(bytes(32), output_rate_hz=30) == bytes(expected)


@pytest.mark.parametrize("rate", [0, 2, 50, 100, 240, 59.9, "60", True])
def test_output_rates_the_dot_does_not_support_are_rejected(rate):
    with pytest.raises(ValueError, match="not one of the DOT's rates"):
        configuration.device_control_write(_current_control(), output_rate_hz=rate)


def test_120_hz_is_rejected_for_streaming_but_allowed_for_recording():
    with pytest.raises(ValueError, match="120 Hz is only for on-sensor recording"):
        configuration.device_control_write(_current_control(), output_rate_hz=120)
    write = configuration.device_control_write(
        _current_control(), output_rate_hz=120, recording=True
    )
    assert write[24:26] == b"\x78\x00"
    assert 120 not in configuration.STREAMING_RATES_HZ


def test_identify_power_off_tag_and_filter_profile_writes_set_their_visit_bits():
    cur = _current_control()
    w = configuration.device_control_write(cur, identify=True)
    assert (w[0], w[1]) == (0x01, 0x01)
    w = configuration.device_control_write(cur, power_off=True)
    assert (w[0], w[2] & 1) == (0x02, 1)
    w = configuration.device_control_write(cur, tag="thigh_left")
    assert (w[0], w[7], w[8:24]) == (0x08, 10, b"thigh_left".ljust(16, b"\x00"))
    w = configuration.device_control_write(cur, tag="thigh_left", identify=True)
    assert w[0] == 0x09  # tag + identify, as the Xsens reader sends it
    w = configuration.device_control_write(cur, filter_profile=configuration.FilterProfile.DYNAMIC)
    assert (w[0], w[26]) == (0x20, 1)
    w = configuration.device_control_write(cur, power_saving_connected=(5, 30))
    assert (w[0], w[3:7]) == (0x04, bytes((10, 0, 5, 30)))


def test_a_shorter_tag_clears_the_rest_of_the_old_one():
    w = configuration.device_control_write(
        configuration.encode_device_control(tag="a long old tag"), tag="new"
    )
    assert configuration.parse_device_control(w).tag == "new"


@pytest.mark.parametrize(
    "tag", ["x" * 17, "left/knee", "a,b", "c:d", "e\\f", "nul\x00", "Oberschenkel-ü"]
)
def test_tags_that_are_too_long_not_ascii_or_contain_separators_are_rejected(tag):
    with pytest.raises(ValueError, match="tag"):
        configuration.device_control_write(_current_control(), tag=tag)


def test_device_control_write_needs_something_to_change_and_the_32_bytes_read():
    with pytest.raises(ValueError, match="nothing to change"):
        configuration.device_control_write(_current_control())
    with pytest.raises(PayloadError, match="bad length"):
        configuration.device_control_write(bytes(31), output_rate_hz=60)
    with pytest.raises(ValueError, match="filter profile must be 0"):
        configuration.device_control_write(_current_control(), filter_profile=2)


def test_device_control_parses_every_documented_field_at_its_offset():
    raw = bytearray(32)
    raw[0:8] = bytes((0x10, 0x01, 0x02, 12, 30, 25, 59, 6))
    raw[8:14] = b"pelvis"
    raw[24:26] = struct.pack("<H", 30)
    raw[26] = 1
    c = configuration.parse_device_control(raw)
    assert c == configuration.DeviceControl(
        visit_index=0x10,
        identify=True,
        power_off=False,
        power_on_by_usb=True,
        power_saving_advertising=(12, 30),
        power_saving_connected=(25, 59),
        tag="pelvis",
        output_rate_hz=30,
        filter_profile=configuration.FilterProfile.DYNAMIC,
    )
    assert configuration.encode_device_control(c) == bytes(raw)


def test_device_control_defaults_are_the_factory_settings_and_round_trip():
    raw = configuration.encode_device_control()
    assert len(raw) == 32
    c = configuration.parse_device_control(raw)
    assert (c.output_rate_hz, c.filter_profile, c.tag) == (60, 0, "Movella DOT")
    assert (c.power_saving_advertising, c.power_saving_connected) == ((10, 0), (30, 0))
    assert raw[7] == len("Movella DOT")
    assert configuration.encode_device_control(c) == raw
    with pytest.raises(PayloadError, match="bad length"):
        configuration.parse_device_control(raw[:-1])


def test_an_emulated_dot_applies_only_the_fields_a_write_flags():
    state = configuration.parse_device_control(_current_control(output_rate_hz=60))
    # the write carries a different tag in bytes 8..23, but only the output rate is flagged
    write = bytearray(configuration.device_control_write(configuration.encode_device_control(tag="other"), output_rate_hz=20))  # fmt: skip
    new = dot_codec.apply_device_control_write(state, write)
    assert (new.output_rate_hz, new.tag) == (20, "pelvis")
    new = dot_codec.apply_device_control_write(new, configuration.device_control_write(bytes(32), tag="shank_left", identify=True))  # fmt: skip
    assert (new.tag, new.identify, new.output_rate_hz) == ("shank_left", True, 20)
    bad_tag = bytearray(configuration.device_control_write(bytes(32), tag="abc"))
    bad_tag[7] = 17  # an invalid length: the DOT ignores the tag
    assert dot_codec.apply_device_control_write(new, bad_tag).tag == "shank_left"
    bad_rate = bytearray(write)
    bad_rate[24:26] = struct.pack("<H", 50)
    with pytest.raises(PayloadError, match="bad output rate"):
        dot_codec.apply_device_control_write(new, bad_rate)


# -- Device Info, Device Report, Battery -----------------------------------------------------


def test_device_info_parses_every_field_at_its_documented_offset():
    raw = (
        bytes.fromhex("934d00cd22d4")  # MAC D4:22:CD:00:4D:93, stored little-endian
        + bytes((2, 4, 0))  # firmware 2.4.0
        + struct.pack("<H", 2021)
        + bytes((10, 28, 13, 45, 7))
        + struct.pack("<I", 0x00070001)
        + struct.pack("<Q", 1234567890123)
        + b"XS-T02"
    )
    assert len(raw) == 34
    info = configuration.parse_device_info(raw)
    assert info.mac == "D4:22:CD:00:4D:93"
    assert info.firmware == "2.4.0" and info.firmware_tuple == (2, 4, 0)
    assert info.build == (2021, 10, 28, 13, 45, 7)
    assert info.build_datetime.isoformat() == "2021-10-28T13:45:07"
    assert (info.softdevice_version, info.serial_number) == (0x00070001, 1234567890123)
    assert (info.product_code, info.hardware_version) == ("XS-T02", 2)
    assert (
        configuration.encode_device_info(
            "D4:22:CD:00:4D:93",
            firmware=(2, 4, 0),
            build=info.build_datetime,
            softdevice_version=0x00070001,
            serial_number=1234567890123,
        )
        == raw
    )


def test_device_info_round_trips_and_tolerates_an_invalid_build_date():
    raw = configuration.encode_device_info(
        "d4-ca-6e-f1-69-3d", firmware="1.6.0", build=(0, 0, 0, 0, 0, 0), product_code="XS-T01"
    )
    info = configuration.parse_device_info(raw)
    assert (info.mac, info.firmware, info.hardware_version) == ("D4:CA:6E:F1:69:3D", "1.6.0", 1)
    assert info.build_datetime is None
    with pytest.raises(PayloadError, match="bad length"):
        configuration.parse_device_info(raw + b"\x00")
    with pytest.raises(ValueError, match="firmware"):
        configuration.encode_device_info("D4:22:CD:00:4D:93", firmware="3.0")


@pytest.mark.parametrize("bad", ["D4:22:CD:00:4D", "D4:22:CD:00:4D:9G", "D4:22-CD:00:4D:93", "6F1A3B2C-0D4E-4F5A-8B6C-7D8E9F0A1B2C"])  # fmt: skip
def test_a_mac_address_must_be_six_hex_bytes(bad):
    with pytest.raises(ValueError, match="MAC"):
        gatt.parse_mac(bad)


def test_device_report_button_click_carries_a_millisecond_timestamp():
    raw = bytes((5, 4)) + struct.pack("<I", 987654) + bytes(30)
    report = configuration.parse_device_report(raw)
    assert (report.kind, report.timestamp_ms) == (
        configuration.DeviceReportType.BUTTON_SINGLE,
        987654,
    )
    assert configuration.encode_device_report(5, 987654) == raw
    off = configuration.parse_device_report(
        configuration.encode_device_report(configuration.DeviceReportType.POWER_OFF)
    )
    assert (off.kind, off.timestamp_ms) == (1, None)
    eight = configuration.parse_device_report(
        bytes((6, 8)) + (2**40).to_bytes(8, "little")
    )  # Rev F
    assert eight.timestamp_ms == 2**40
    with pytest.raises(PayloadError):
        configuration.parse_device_report(bytes(37))


def test_battery_is_level_percent_and_charging_flag():
    assert configuration.parse_battery(bytes((87, 1))) == configuration.Battery(
        level_percent=87, charging=True
    )
    assert configuration.parse_battery(bytearray((5, 0))) == configuration.Battery(5, False)
    for level in (0, 42, 100):
        for charging in (False, True):
            b = configuration.parse_battery(configuration.encode_battery(level, charging))
            assert (b.level_percent, b.charging) == (level, charging)


@pytest.mark.parametrize(("raw", "reason"), [(b"\x50", "bad length"), (b"\x50\x00\x00", "bad length"), (b"\x65\x00", "bad value"), (b"\x50\x02", "bad value")])  # fmt: skip
def test_malformed_battery_values_are_rejected(raw, reason):
    with pytest.raises(PayloadError) as e:
        configuration.parse_battery(raw)
    assert e.value.reason == reason


def test_battery_encoder_rejects_levels_outside_0_to_100():
    with pytest.raises(ValueError):
        configuration.encode_battery(101, False)


# -- Message service (§3.5) ------------------------------------------------------------------

SPEC_MESSAGES = [  # the 15 examples of §3.5 whose printed checksum is right
    ("GetSyncStatus", "02 01 08 F5"),
    ("SyncStatus synced", "02 02 51 04 A7"),
    ("SyncStatus un-synced", "02 02 51 09 A2"),
    ("StartSync D4:22:CD:AA:BB:CC", "02 07 01 CC BB AA CD 22 D4 02"),
    ("StartSync D4:CA:6E:F1:69:3D", "02 07 01 3D 69 F1 6E CA D4 53"),
    ("Sync ACK success", "02 02 03 00 F9"),
    ("StopSync", "02 01 02 FB"),
    ("StopSyncResult", "02 02 50 00 AC"),
    ("Recording GetState", "01 01 02 FC"),
    ("Recording GetState ack", "01 03 01 06 02 F3"),
    ("StopRecording", "01 01 41 BD"),
    ("RequestFileInfo(1)", "01 02 60 01 9C"),
    ("RequestFileData(7)", "01 02 70 07 86"),
    ("SelectExportData", "01 09 74 00 01 05 06 07 08 09 0A 54"),
    ("RevertToFactorySettings", "03 01 04 F8"),
]


@pytest.mark.parametrize(("name", "hexbytes"), SPEC_MESSAGES, ids=[m[0] for m in SPEC_MESSAGES])
def test_every_spec_message_has_our_checksum_and_round_trips(name, hexbytes):
    frame = bytes.fromhex(hexbytes)
    assert messages.message_checksum(frame[:-1]) == frame[-1]
    assert sum(frame) % 256 == 0
    m = messages.parse_message(frame)
    assert m.mid == frame[0] and m.rid == frame[2] and len(m.payload) == frame[1] - 1
    assert messages.build_message(m.mid, m.rid, m.payload) == frame


def test_the_start_recording_example_printed_checksum_is_the_spec_erratum_and_ours_is_consistent():
    # StartRecording, UTC 0x5B3B50DF (2018-07-03 10:33:03), 30 min: the spec prints checksum E0,
    # but E0 does not make the byte sum 0 mod 256; E4 does (reference §3.5 / §7 item 1).
    printed = bytes.fromhex("01 07 40 DF 50 3B 5B 08 07 E0")
    with pytest.raises(PayloadError) as e:
        messages.parse_message(printed)
    assert e.value.reason == "bad checksum"
    ours = messages.build_message(
        messages.MID_RECORDING, 0x40, struct.pack("<IH", 0x5B3B50DF, 30 * 60)
    )
    assert ours == printed[:-1] + b"\xe4"
    assert sum(ours) % 256 == 0 and sum(printed) % 256 != 0
    assert messages.parse_message(ours).payload == printed[3:-1]


def test_start_sync_puts_the_root_mac_in_reversed_byte_order():
    assert messages.start_sync("D4:22:CD:AA:BB:CC") == bytes.fromhex(
        "02 07 01 CC BB AA CD 22 D4 02"
    )
    assert messages.start_sync("d4:ca:6e:f1:69:3d") == bytes.fromhex(
        "02 07 01 3D 69 F1 6E CA D4 53"
    )
    assert (
        messages.parse_start_sync(messages.start_sync("D4:22:CD:00:4D:93")) == "D4:22:CD:00:4D:93"
    )
    with pytest.raises(PayloadError, match="not start sync"):
        messages.parse_start_sync(messages.stop_sync())


def test_stop_sync_and_get_sync_status_are_the_spec_frames():
    assert messages.stop_sync() == bytes.fromhex("02 01 02 FB")
    assert messages.get_sync_status() == bytes.fromhex("02 01 08 F5")


def test_sync_replies_parse_to_their_meaning_and_the_encoders_make_the_spec_frames():
    assert messages.encode_sync_status(True) == bytes.fromhex("02 02 51 04 A7")
    assert messages.encode_sync_status(False) == bytes.fromhex("02 02 51 09 A2")
    assert messages.encode_sync_ack() == bytes.fromhex("02 02 03 00 F9")
    assert messages.encode_stop_sync_result() == bytes.fromhex("02 02 50 00 AC")
    assert messages.parse_sync_status(bytes.fromhex("02 02 51 04 A7")) is True
    assert messages.parse_sync_status(bytes.fromhex("02 02 51 09 A2")) is False
    ack = messages.parse_sync_reply(bytes.fromhex("02 02 03 00 F9"))
    assert (ack.rid, ack.succeeded, ack.result, ack.synced) == (messages.SyncId.ACK, True, messages.SyncResult.SUCCESS, None)  # fmt: skip
    skew = messages.parse_sync_reply(messages.encode_sync_ack(messages.SyncResult.SKEW_TOO_LARGE))
    assert (skew.succeeded, skew.result) == (False, messages.SyncResult.SKEW_TOO_LARGE)
    stop = messages.parse_sync_reply(bytes.fromhex("02 02 50 00 AC"))
    assert (stop.rid, stop.succeeded, stop.result) == (messages.SyncId.STOP_SYNC_RESULT, True, None)
    assert not messages.parse_sync_reply(messages.encode_stop_sync_result(False)).succeeded
    with pytest.raises(PayloadError, match="not a sync status"):
        messages.parse_sync_status(bytes.fromhex("02 02 03 00 F9"))
    with pytest.raises(PayloadError, match="not a sync reply"):
        messages.parse_sync_reply(bytes.fromhex("01 01 02 FC"))


def test_an_acknowledge_padded_to_160_bytes_with_zeros_parses():
    padded = bytes.fromhex("02 02 03 00 F9").ljust(160, b"\x00")
    assert messages.parse_sync_reply(padded).succeeded


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        ("02 01 08 F4", "bad checksum"),
        ("02 02 51 04", "too short"),  # LEN says 2 data bytes + checksum
        ("02 00 FE", "too short"),
        ("02 00 FE 00", "bad length"),  # LEN 0: not even the message's own id
        ("02 9E 00 00" + " 00" * 156, "bad length"),  # LEN 158 > 157
        ("02 01 08 F5 01", "non-zero padding"),
        ("02 01 08 F5" + " 00" * 157, "too long"),  # 161 bytes
    ],
)
def test_malformed_message_frames_are_rejected_with_a_reason(raw, reason):
    with pytest.raises(PayloadError) as e:
        messages.parse_message(bytes.fromhex(raw))
    assert e.value.reason == reason


def test_message_data_is_limited_to_157_bytes():
    frame = messages.build_message(messages.MID_CONFIGURATION, 0x04, bytes(156))
    assert len(frame) == 160 == messages.MESSAGE_MAX_SIZE
    assert messages.parse_message(frame).payload == bytes(156)
    with pytest.raises(ValueError):
        messages.build_message(messages.MID_CONFIGURATION, 0x04, bytes(157))
    with pytest.raises(ValueError):
        messages.build_message(0x100, 0)
