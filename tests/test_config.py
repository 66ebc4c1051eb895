"""Configuration files: typed values, layering, and one clear message per mistake."""

import math
from pathlib import Path

import pytest
import yaml

from legcap.config import (
    DEFAULT_CONFIG_PATH,
    SEGMENTS,
    Config,
    config_to_mapping,
    load_config,
    parse_config_mapping,
    parse_noise_option,
)
from legcap.errors import UserError


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cfg.yaml"
    p.write_text(text)
    return p


def default_text() -> str:
    return DEFAULT_CONFIG_PATH.read_text()


def test_the_shipped_default_config_loads_with_all_five_sensors():
    cfg = load_config()
    assert set(cfg.sensors) == set(SEGMENTS)
    assert cfg.rate_hz == 60 and cfg.body.thigh_length_m["left"] == 0.45
    assert cfg.filter.G == 1e-6 and cfg.filter.R == 4e-4


def test_a_written_config_reads_back_identically(tmp_path):
    cfg = load_config()
    path = write(tmp_path, yaml.safe_dump(config_to_mapping(cfg)))
    assert load_config(path) == cfg


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("body:", "bodee:"), r"cfg\.yaml: bodee: expected one of the keys rate_hz, sensors, body, filter"),
        (("thigh_length_m: {left: 0.45", "thigh_length_m: {left: -0.45"),
         r"body\.thigh_length_m\.left: expected a segment length in metres, 0\.05 to 1\.5, got -0\.45"),
        (("R: 4.0e-4", "R: lots"), r"filter\.R: expected a variance from 1e-12 to 1000.*got 'lots'"),
        (("  shank_right: {device_tag: shank_right, mounting: [1, 0, 0, 0]}\n", ""),
         r"sensors: expected all five segments .*missing shank_right"),
        (("thigh_left:  {", "thigh_lef:  {"), r"sensors\.thigh_lef: expected one of the keys pelvis"),
        (("rate_hz: 60", "rate_hz: 5000"), r"rate_hz: expected a rate in Hz from 1 to 1000, got 5000"),
        (("rate_hz: 60", "rate_hz: sixty"), r"rate_hz: expected a rate in Hz.*got 'sixty'"),
        (("pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0]}",
          "pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 1]}"),
         r"sensors\.pelvis\.mounting: expected a unit quaternion \[w, x, y, z\] of norm 1"),
        (("G: 1.0e-6", "G: [1.0e-6, 2.0e-6]"), r"filter\.G: expected a variance from 1e-12 to 1000 or a list of four"),
        (("pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0]}",
          "pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0], heading_rad: 90deg}"),
         r"sensors\.pelvis\.heading_rad: expected an angle in radians, got '90deg'"),
    ],
)  # fmt: skip
def test_a_mistake_names_the_file_the_key_and_what_was_expected(tmp_path, edit, message):
    old, new = edit
    text = default_text()
    assert old in text
    path = write(tmp_path, text.replace(old, new))
    with pytest.raises(UserError, match=message) as info:
        load_config(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_broken_yaml_is_reported_with_its_line(tmp_path):
    path = write(tmp_path, "rate_hz: 60\nbody: [unclosed\n")
    with pytest.raises(UserError, match=r"cfg\.yaml: line \d+: not valid YAML"):
        load_config(path)


def test_a_missing_config_file_is_one_clear_error(tmp_path):
    with pytest.raises(UserError, match="file not found"):
        load_config(tmp_path / "nope.yaml")


def test_later_layers_win_key_by_key():
    base = load_config()
    session_layer = {"body": {"thigh_length_m": {"left": 0.5}}, "filter": {"R": 1e-3}}
    cfg = parse_config_mapping(session_layer, "session.yaml", base, in_session=True)
    assert cfg.body.thigh_length_m == {"left": 0.5, "right": 0.45}  # right kept from the config
    assert cfg.filter.R == 1e-3 and cfg.filter.G == base.filter.G


def test_session_only_keys_are_refused_in_a_config_file():
    with pytest.raises(UserError, match="events: expected one of the keys"):
        parse_config_mapping({"events": []}, "cfg.yaml", Config())


def test_noise_options_take_a_number_or_four():
    assert parse_noise_option("2e-6", "--G") == 2e-6
    assert parse_noise_option("1e-6,1e-6,2e-6,2e-6", "--G") == (1e-6, 1e-6, 2e-6, 2e-6)
    for bad in ("x", "0", "-1", "1,2"):
        with pytest.raises(UserError, match="--G"):
            parse_noise_option(bad, "--G")


def test_a_heading_turn_reads_back_and_is_wrapped_to_one_turn(tmp_path):
    text = default_text().replace(
        "pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0]}",
        "pelvis:      {device_tag: pelvis,      mounting: [1, 0, 0, 0], heading_rad: 7.0}",
    )
    cfg = load_config(write(tmp_path, text))
    assert cfg.sensors["pelvis"].heading_rad == pytest.approx(7.0 - 2 * math.pi)
    assert cfg.headings()[0] == pytest.approx(
        [math.cos(3.5 - math.pi), 0.0, 0.0, math.sin(3.5 - math.pi)]
    )
