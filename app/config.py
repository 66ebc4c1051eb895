"""Configuration: sensor map, body model, filter noise and rate, read from YAML into typed objects.

`static_configs/*.yaml` and a session's `session.yaml` use the same keys (rate_hz, sensors, body,
filter). Values are layered: built-in defaults < config file < the session's own values < command
line. Every mistake is reported as one `UserError` naming the file, the key and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from legcap.bundled import default_config_path
from legcap.errors import UserError
from legcap.escaping import excerpt
from legcap.formats.yamlfile import read_yaml
from legcap.quaternion import from_axis_angle
from legcap.types import Array

SEGMENTS: tuple[str, ...] = ("pelvis", "thigh_left", "thigh_right", "shank_left", "shank_right")
SIDES: tuple[str, ...] = ("left", "right")
JOINTS: tuple[str, ...] = (
    "hip_left", "hip_right", "knee_left", "knee_right", "ankle_left", "ankle_right",
)  # fmt: skip


#: The installed default configuration (package data; the repository's static_configs/default.yaml).
DEFAULT_CONFIG_PATH = default_config_path()

Noise = float | tuple[float, float, float, float]

#: Accepted ranges. Rates: any a recording may have (imported data may be 100 Hz; live
#: acquisition checks the DOT's own rates, legcap.ble.configuration.STREAMING_RATES_HZ).
#: Noise variances (per tick): wide enough for any tuning, narrow enough that g/r and the steady
#: gain (legcap.qkf.steady_gain) stay finite. Lengths: a thigh or shank of a child to a tall adult.
RATE_RANGE_HZ = (1.0, 1000.0)
NOISE_RANGE = (1e-12, 1e3)
LENGTH_RANGE_M = (0.05, 1.5)
#: Largest |coordinate| of a hip position in the pelvis frame (m).
HIP_RANGE_M = 1.0


@dataclass(frozen=True)
class SensorConfig:
    """One sensor of the map.

    device_tag / address: how the DOT is found (its tag, or its Bluetooth address).
    mounting: constant quaternion m with q_segment = q_sensor ⊗ m (identity = the paper's assumption).
    heading_rad: the turn about the vertical (rad) from this DOT's navigation frame into the one
        all sensors share, applied first: q_segment = R_z(heading) ⊗ q_sensor ⊗ m (0 after a
        common heading reset; a calibration with a pedalling bout finds it otherwise).
    file: the sensor's CSV inside a session folder (sessions only).
    clock_offset_us, clock_drift_ppm: session clock = sensor clock + offset + drift·(t − t_first).
    """

    device_tag: str | None = None
    address: str | None = None
    mounting: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    file: str | None = None
    clock_offset_us: float = 0.0
    clock_drift_ppm: float = 0.0


@dataclass(frozen=True)
class BodyModel:
    """Limb lengths (m) and hip positions (m, in frame C: the pelvis segment's frame), per side."""

    thigh_length_m: dict[str, float] = field(default_factory=lambda: {"left": 0.45, "right": 0.45})
    shank_length_m: dict[str, float] = field(default_factory=lambda: {"left": 0.43, "right": 0.43})
    hip_position_m: dict[str, tuple[float, float, float]] = field(
        default_factory=lambda: {"left": (-0.05, 0.09, -0.10), "right": (-0.05, -0.09, -0.10)}
    )


@dataclass(frozen=True)
class FilterConfig:
    """Filter noise: G, R per-tick variances (a scalar or four diagonal values); gap limit (s);
    smoother: recorded sessions get the forward–backward pass (False: the paper's causal filter)."""

    G: Noise = 1e-6
    R: Noise = 4e-4
    max_gap_s: float = 0.5
    smoother: bool = True


@dataclass(frozen=True)
class Config:
    rate_hz: float = 60.0
    sensors: dict[str, SensorConfig] = field(
        default_factory=lambda: {s: SensorConfig(device_tag=s) for s in SEGMENTS}
    )
    body: BodyModel = field(default_factory=BodyModel)
    filter: FilterConfig = field(default_factory=FilterConfig)
    data_dir: str | None = None  # config files only: legcap.datafolder (None: ~/legcap)

    def mountings(self) -> Array:
        """`(5, 4)` mounting quaternions in SEGMENTS order."""
        return np.array([self.sensors[s].mounting for s in SEGMENTS], dtype=float)

    def headings(self) -> Array:
        """`(5, 4)` quaternions of the sensors' heading turns (`SensorConfig.heading_rad`)."""
        turns = np.array([self.sensors[s].heading_rad for s in SEGMENTS], dtype=float)
        return from_axis_angle(np.array([0.0, 0.0, 1.0]), turns)


# ------------------------------------------------------------------------------------------------
# Reading and validation
# ------------------------------------------------------------------------------------------------

#: Keys a session.yaml may carry besides the configuration keys.
SESSION_ONLY_KEYS = ("format", "reference", "recording", "calibrations", "events")
CONFIG_KEYS = ("rate_hz", "sensors", "body", "filter")


#: The `Where.source` of a command-line option.
COMMAND_LINE = "command line"


class Where:
    """The place a value came from, for error messages: `file: key.sub.key`."""

    def __init__(self, source: str, path: tuple[str, ...] = ()) -> None:
        self.source, self.path = source, path

    def __truediv__(self, key: object) -> Where:
        # A key is quoted like a value when it is long or odd (a key can be any YAML scalar).
        plain = isinstance(key, str) and len(key) <= 40 and key.isprintable()
        return Where(self.source, (*self.path, str(key) if plain else excerpt(key, 40)))

    def fail(self, expected: str, got: Any = None, *, show_got: bool = True) -> UserError:
        tail = f", got {excerpt(got)}" if show_got else ""
        return self.error(f"expected {expected}{tail}")

    def error(self, text: str) -> UserError:
        key = ".".join(self.path) or "(top level)"
        # An option names itself (`--G: …`); a file's key is named after its file.
        return UserError(
            f"{key}: {text}" if self.source == COMMAND_LINE else f"{self.source}: {key}: {text}"
        )


def number(
    value: Any,
    at: Where,
    what: str = "a number",
    *,
    low: float = -math.inf,
    high: float = math.inf,
    above: float | None = None,
) -> float:
    """A finite number in [low, high] (and > `above`) from `value`, else one `UserError` naming
    the place, what was expected and (an excerpt of) what was there."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise at.fail(what, value)
    try:
        v = float(value)
    except OverflowError:  # an int beyond 1e308
        v = math.inf
    if not math.isfinite(v):
        raise at.fail(f"a finite number ({what})", value)
    if v < low or v > high or (above is not None and v <= above):
        raise at.fail(what, value)
    return v


def checked_rate(value: Any, source: str, key: str = "rate_hz") -> float:
    """A sampling rate in RATE_RANGE_HZ (Hz) read from `source` (a file), else one `UserError`:
    a session with any other rate could not be opened again."""
    low, high = RATE_RANGE_HZ
    return number(
        value, Where(source) / key, f"a rate in Hz from {low:g} to {high:g}", low=low, high=high
    )


def _mapping(value: Any, at: Where, allowed: tuple[str, ...], what: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise at.fail(f"a mapping with keys {', '.join(allowed)}", value)
    for key in value:
        if key not in allowed:
            raise (at / key).fail(f"one of the keys {', '.join(allowed)} ({what})", show_got=False)
    return value


def _sided(value: Any, at: Where, parse: Callable[[Any, Where], Any]) -> dict[str, Any]:
    data = _mapping(value, at, SIDES, "one value per leg")
    return {side: parse(data[side], at / side) for side in SIDES if side in data}


def _length(value: Any, at: Where) -> float:
    low, high = LENGTH_RANGE_M
    return number(value, at, f"a segment length in metres, {low:g} to {high:g}", low=low, high=high)


def _vector3(value: Any, at: Where) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise at.fail("a list of three numbers [x, y, z] in metres", value)
    what = f"a list of three numbers [x, y, z] in metres, each within ±{HIP_RANGE_M:g}"
    x, y, z = (number(v, at, what, low=-HIP_RANGE_M, high=HIP_RANGE_M) for v in value)
    return (x, y, z)


def unit_quaternion(value: Any, at: Where) -> tuple[float, float, float, float]:
    what = "a unit quaternion [w, x, y, z]"
    if not isinstance(value, list | tuple) or len(value) != 4:
        raise at.fail(what, value)
    q = np.array([number(v, at, what) for v in value])
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise at.fail(f"{what} of norm 1", value)
    q = q / np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _parse_noise(value: Any, at: Where | str) -> Noise:
    """A noise variance: a positive number or four positive numbers (a diagonal)."""
    at = at if isinstance(at, Where) else Where(at)
    low, high = NOISE_RANGE
    what = f"a variance from {low:g} to {high:g} or a list of four"
    if isinstance(value, list | tuple):
        if len(value) != 4:
            raise at.fail(what, value)
        a, b, c, d = (number(v, at, what, low=low, high=high) for v in value)
        return (a, b, c, d)
    return number(value, at, what, low=low, high=high)


def parse_noise_option(text: str, option: str) -> Noise:
    """`--G 1e-6` or `--G 1e-6,1e-6,2e-6,2e-6` → a noise setting."""
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        raise UserError(
            f"{option}: expected a positive number or four comma-separated numbers, "
            f"got {excerpt(text)}"
        ) from None
    return _parse_noise(parts if len(parts) > 1 else parts[0], Where(COMMAND_LINE, (option,)))


def parse_mounting_option(segment: str, text: str) -> tuple[float, float, float, float]:
    """`--mounting thigh_left=0,0,1,0` → a unit quaternion for that segment."""
    if segment not in SEGMENTS:
        raise UserError(f"--mounting {segment}=…: expected one of {', '.join(SEGMENTS)}")
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--mounting {segment}={text}: expected four numbers w,x,y,z") from None
    return unit_quaternion(values, Where(COMMAND_LINE, (f"--mounting {segment}",)))


def _sensor(value: Any, at: Where, *, in_session: bool) -> dict[str, Any]:
    if isinstance(value, str) and in_session:
        return {"file": value}  # shorthand: `pelvis: pelvis.csv`
    keys = ("file", "device_tag", "address", "mounting", "heading_rad", "clock")
    data = _mapping(value, at, keys, "a sensor's settings")
    out: dict[str, Any] = {}
    for key in ("device_tag", "address", "file"):
        if key in data:
            v = data[key]
            if v is not None and not isinstance(v, str | int):
                raise (at / key).fail("a text value", v)
            out[key] = None if v is None else str(v)
    if "file" in out and (out["file"] is None or "/" in out["file"] or "\\" in out["file"]):
        raise (at / "file").fail("a file name inside the session folder", data["file"])
    if "mounting" in data:
        out["mounting"] = unit_quaternion(data["mounting"], at / "mounting")
    if "heading_rad" in data:
        v = number(data["heading_rad"], at / "heading_rad", "an angle in radians")
        out["heading_rad"] = math.remainder(v, 2 * math.pi)
    if "clock" in data:
        clock = _mapping(data["clock"], at / "clock", ("offset_us", "drift_ppm"), "clock mapping")
        if "offset_us" in clock:
            out["clock_offset_us"] = number(
                clock["offset_us"], at / "clock" / "offset_us", "microseconds within ±1e15",
                low=-1e15, high=1e15,
            )  # fmt: skip
        if "drift_ppm" in clock:
            out["clock_drift_ppm"] = number(
                clock["drift_ppm"], at / "clock" / "drift_ppm", "a drift in ppm within ±1e5",
                low=-1e5, high=1e5,
            )  # fmt: skip
    return out


def parse_config_mapping(
    data: dict[str, Any], source: str, base: Config, *, in_session: bool = False
) -> Config:
    """Layer the configuration keys of `data` (from `source`) over `base`.

    A session file may also hold SESSION_ONLY_KEYS (read by legcap.formats.session); anything else is
    an error.
    """
    at = Where(source)
    allowed = CONFIG_KEYS + (SESSION_ONLY_KEYS if in_session else ("data_dir",))
    _mapping(data, at, allowed, "session file" if in_session else "configuration file")
    cfg = base
    if "data_dir" in data:
        if not isinstance(data["data_dir"], str) or not data["data_dir"].strip():
            raise (at / "data_dir").fail("a folder path", data["data_dir"])
        cfg = replace(cfg, data_dir=data["data_dir"].strip())
    if "rate_hz" in data:
        cfg = replace(cfg, rate_hz=checked_rate(data["rate_hz"], source))
    if "sensors" in data:
        sensors_at = at / "sensors"
        raw = _mapping(data["sensors"], sensors_at, SEGMENTS, "segment names")
        missing = [s for s in SEGMENTS if s not in raw]
        if missing:
            raise sensors_at.fail(
                f"all five segments {', '.join(SEGMENTS)}; missing {', '.join(missing)}",
                show_got=False,
            )
        sensors = dict(cfg.sensors)
        for seg in SEGMENTS:
            fields = _sensor(raw[seg], sensors_at / seg, in_session=in_session)
            sensors[seg] = replace(sensors.get(seg, SensorConfig()), **fields)
        cfg = replace(cfg, sensors=sensors)
    if "body" in data:
        b_at = at / "body"
        raw = _mapping(
            data["body"], b_at, ("thigh_length_m", "shank_length_m", "hip_position_m"), "body model"
        )
        body = cfg.body
        for key, parse in (
            ("thigh_length_m", _length),
            ("shank_length_m", _length),
            ("hip_position_m", _vector3),
        ):
            if key in raw:
                merged = {**getattr(body, key), **_sided(raw[key], b_at / key, parse)}
                body = replace(body, **{key: merged})
        cfg = replace(cfg, body=body)
    if "filter" in data:
        f_at = at / "filter"
        raw = _mapping(data["filter"], f_at, ("G", "R", "max_gap_s", "smoother"), "filter settings")
        flt = cfg.filter
        if "G" in raw:
            flt = replace(flt, G=_parse_noise(raw["G"], f_at / "G"))
        if "R" in raw:
            flt = replace(flt, R=_parse_noise(raw["R"], f_at / "R"))
        if "max_gap_s" in raw:
            gap = number(
                raw["max_gap_s"],
                f_at / "max_gap_s",
                "seconds > 0, at most 3600",
                above=0,
                high=3600,
            )
            flt = replace(flt, max_gap_s=gap)
        if "smoother" in raw:
            if not isinstance(raw["smoother"], bool):
                raise (f_at / "smoother").fail("true or false", raw["smoother"])
            flt = replace(flt, smoother=raw["smoother"])
        cfg = replace(cfg, filter=flt)
    return cfg


def load_config(path: Path | None = None) -> Config:
    """The built-in defaults overlaid with a config file (default: static_configs/default.yaml)."""
    if path is None:
        path = DEFAULT_CONFIG_PATH
        if not path.is_file():  # a broken install, not a user's mistake: say so instead of guessing
            raise UserError(f"{path}: the default configuration is missing; reinstall legcap")
    return parse_config_mapping(read_yaml(path), str(path), Config())


def config_to_mapping(cfg: Config, *, in_session: bool = False) -> dict[str, Any]:
    """The YAML form of a configuration (the same keys that `parse_config_mapping` reads)."""

    def noise(v: Noise) -> float | list[float]:
        return list(v) if isinstance(v, tuple) else float(v)

    sensors: dict[str, Any] = {}
    for seg in SEGMENTS:
        s = cfg.sensors[seg]
        entry: dict[str, Any] = {}
        if in_session:
            entry["file"] = s.file or f"{seg}.csv"
        entry["device_tag"] = s.device_tag
        if s.address:
            entry["address"] = s.address
        entry["mounting"] = [float(v) for v in s.mounting]
        if s.heading_rad:
            entry["heading_rad"] = float(s.heading_rad)
        if in_session:
            entry["clock"] = {
                "offset_us": float(s.clock_offset_us),
                "drift_ppm": float(s.clock_drift_ppm),
            }
        sensors[seg] = entry
    b = cfg.body
    where = {} if in_session or cfg.data_dir is None else {"data_dir": cfg.data_dir}
    return {
        **where,
        "rate_hz": float(cfg.rate_hz),
        "sensors": sensors,
        "body": {
            "thigh_length_m": {k: float(v) for k, v in b.thigh_length_m.items()},
            "shank_length_m": {k: float(v) for k, v in b.shank_length_m.items()},
            "hip_position_m": {k: [float(x) for x in v] for k, v in b.hip_position_m.items()},
        },
        "filter": {
            "G": noise(cfg.filter.G),
            "R": noise(cfg.filter.R),
            "max_gap_s": float(cfg.filter.max_gap_s),
            "smoother": bool(cfg.filter.smoother),
        },
    }


def isotropic(noise: float | tuple[float, ...]) -> float:
    """One number for a slider: the value itself, or the geometric mean of a diagonal."""
    if isinstance(noise, tuple):
        return float(math.exp(sum(math.log(v) for v in noise) / len(noise)))
    return float(noise)
