"""Semi-physical simulator of lower-limb motion with five DOT sensors.

Truth: a motion (legcap.sources.motions: pedalling by default, walking, seated knee extension,
sit-to-stand, squats) gives the pelvis's own orientation and each leg's hip and knee angles over
a cycle angle whose rate wanders slowly (pedalling: the crank at `cadence_rpm`; legs in
anti-phase, hip 20–60°, knee 30–110°, with a little hip ab/adduction and rotation; the pelvis
nearly still), optionally after a still standing pose. Segment orientations come from these
angles through the inverse of legcap.kinematics' angle definitions; body-frame angular rates are
their exact derivatives.

Sensors, as a DOT would stream them: orientation = slow heading drift ⊗ (optionally the device's
own low-pass of) truth ⊗ noise (white plus a correlated part, a few degrees by default, a few
tenths with `SimulationSettings.dot_like`), sign convention w ≥ 0 (so hemispheres flip as real
exports do); gyroscope = truth + constant bias + white noise; samples at the nominal rate on a
µs clock, optionally lost at random. Straps may sit rotated on their segments and each DOT may
keep its own heading. Everything is drawn from one seeded generator: same seed, same session
(and the default pedalling draws the same numbers it always did: the bundled demo recording).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from legcap import quaternion as quat
from legcap.config import JOINTS, SEGMENTS, SIDES, BodyModel, Config
from legcap.formats.session import Reference, SensorSamples, write_session
from legcap.kinematics import joint_positions, shank_from_knee_angle, thigh_from_hip_angles
from legcap.sources.motions import DEFAULT_CYCLE_S, GENERATORS, MOTIONS, PedallingRanges, Pose
from legcap.types import Array, BoolArray, IntArray


@dataclass(frozen=True)
class SimulationSettings:
    """Parameters of a simulated session (angles in degrees, rates in rad/s unless named)."""

    seconds: float = 60.0
    seed: int = 0
    loss: float = 0.0  # fraction of samples lost, independently per sensor and sample
    rate_hz: float = 60.0
    cadence_rpm: float = 60.0
    hip_flexion_deg: tuple[float, float] = (20.0, 60.0)  # min, max over a revolution
    knee_flexion_deg: tuple[float, float] = (30.0, 110.0)
    orientation_noise_deg: float = 1.5  # white, per axis (1σ)
    correlated_noise_deg: float = 1.0  # first-order Gauss–Markov, per axis (1σ)
    correlated_noise_tau_s: float = 0.3
    heading_drift_deg_per_sqrt_min: float = 0.5  # random walk of each sensor's heading
    gyro_noise_rad_s: float = 0.01  # white, per axis (1σ)
    gyro_bias_rad_s: float = 0.01  # constant per sensor and axis (1σ)
    standing_s: float = 0.0  # a still standing pose first (legs straight), then 2 s into pedalling
    mounting_error_deg: float = 0.0  # each sensor strapped rotated by this angle (random axes)
    heading_offset_deg: float = 0.0  # each sensor's own heading differs by up to ± this (no reset)
    body: BodyModel = field(default_factory=BodyModel)
    motion: str = "pedalling"  # one of legcap.sources.motions.MOTIONS
    cycle_s: float = 0.0  # a non-pedalling motion's cycle (s); 0: the motion's DEFAULT_CYCLE_S
    turn_deg: float = 0.0  # walking: the body turns by this much (left > 0) halfway, over 2 s
    device_smoothing_s: float = 0.0  # the sensor's own low-pass of its orientation (τ, s; 0: none)
    output: str = "paper-like"  # which preset made the noise: "white-noise", "dot-like" (a label)

    @classmethod
    def white_noise(
        cls, orientation_noise_deg: float = 2.0, gyro_noise_rad_s: float = 0.2, **other: Any
    ) -> SimulationSettings:
        """Only white noise of the stated standard deviations (per axis): no correlated part,
        heading drift or gyroscope bias, so the filter's model holds and the true g and r are
        known (`legcap.tuning.white_noise_truth`)."""
        return cls(
            orientation_noise_deg=orientation_noise_deg, gyro_noise_rad_s=gyro_noise_rad_s,
            correlated_noise_deg=0.0, heading_drift_deg_per_sqrt_min=0.0, gyro_bias_rad_s=0.0,
            output="white-noise", **other,
        )  # fmt: skip

    @classmethod
    def dot_like(cls, **other: Any) -> SimulationSettings:
        """Orientation output as an Xsens DOT's own sensor fusion gives it (`other`: any other
        setting, e.g. motion, seconds, mounting_error_deg).

        - white orientation noise 0.25° per axis and a correlated part of 0.3° with τ = 1 s: a
          fused orientation is steady to a few tenths of a degree and its error wanders slowly
          (the fusion's own gyro integration and accelerometer corrections), not the 1.5° + 1° of
          the paper-like default;
        - the device's smoothing: a first-order low-pass of the orientation with τ = 30 ms,
          which delays slow motion by τ − half a sample (22 ms at 60 Hz): the few tens of ms real
          fused output trails optical truth by. On fast motion this lag alone costs degrees:
          walking's knee flexion 4.0° RMSE raw (1.2° once shifted by the lag), pedalling at
          90 rpm 5.8° (1.1°), a seated knee extension 1.2° (0.5°);
        - heading drift 0.2°/√min (the DOT's fusion holds its heading well over minutes);
        - gyroscope white noise 0.002 rad/s (0.11 °/s per sample at 60 Hz: the DOT's noise
          density with vibration) and a constant bias of 0.003 rad/s (0.17 °/s, 1σ) per axis.
        """
        values: dict[str, Any] = dict(
            orientation_noise_deg=0.25, correlated_noise_deg=0.3, correlated_noise_tau_s=1.0,
            device_smoothing_s=0.03, heading_drift_deg_per_sqrt_min=0.2,
            gyro_noise_rad_s=0.002, gyro_bias_rad_s=0.003, output="dot-like",
        )  # fmt: skip
        return cls(**(values | other))


@dataclass(frozen=True)
class Simulation:
    """A simulated session. N samples, 5 sensors in SEGMENTS order.

    time_us `(N,)` sensor clock; q_true `(N, 5, 4)` segment orientations; omega_true `(N, 5, 3)`
    body-frame rate (rad/s); q_meas, gyr_meas: what the sensors send; received `(N, 5)`;
    positions `(N, 6, 3)` true joint positions in frame C (m); knee_flexion `(N, 2)` rad (left,
    right); cadence_rpm `(N,)` the motion's cycles per minute (crank revolutions, strides,
    repetitions; 0 until the motion has fully started); mounting `(5, 4)` the true strap
    rotations (q_segment = q_sensor ⊗ mounting; identity without mounting errors);
    heading_offset `(5,)` each sensor's navigation frame turned about the vertical (rad; zeros
    without offsets); angles: the truth angles (rad, each `(N,)`): pelvis_yaw/pitch/roll and,
    per side, hip_flexion/abduction/rotation and knee_flexion/abduction/rotation (keys
    `<angle>_<side>`).
    """

    settings: SimulationSettings
    time_us: IntArray
    q_true: Array
    omega_true: Array
    q_meas: Array
    gyr_meas: Array
    received: BoolArray
    positions: Array
    knee_flexion: Array
    cadence_rpm: Array
    mounting: Array
    heading_offset: Array
    angles: dict[str, Array] = field(default_factory=dict)


def _crank_angle(t: Array, s: SimulationSettings, wander: tuple[float, float]) -> Array:
    """The motion's cycle angle (rad; a crank angle when pedalling), its rate wandering ±4 % over
    ~20 s: cadence_rpm for pedalling, one cycle per `cycle_s` (or the motion's default) else."""
    amp, phase = wander
    f = s.cadence_rpm / 60.0 if s.motion == "pedalling" else 1.0 / _cycle_s(s)
    w = 2 * np.pi / 20.0
    return 2 * np.pi * f * (t + amp * np.sin(w * t + phase) / w)


def _cycle_s(s: SimulationSettings) -> float:
    """One cycle of a non-pedalling motion (s)."""
    return s.cycle_s if s.cycle_s > 0 else DEFAULT_CYCLE_S[s.motion]


def _envelope(t: Array, s: SimulationSettings) -> Array:
    """0 while standing, a smooth 2 s rise, then 1 (the motion)."""
    if s.standing_s <= 0:
        return np.ones_like(t)
    x = np.clip((t - s.standing_s) / 2.0, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _turn(t: Array, s: SimulationSettings) -> Array:
    """The body's heading change (rad) at times t: `turn_deg` over 2 s (a smooth step) centred
    halfway through the motion."""
    middle = s.standing_s + 0.5 * (s.seconds - s.standing_s)
    x = np.clip((t - middle + 1.0) / 2.0, 0.0, 1.0)
    turn: Array = np.radians(s.turn_deg) * x * x * (3.0 - 2.0 * x)
    return turn


def _joint_angles(t: Array, s: SimulationSettings, motion: dict[str, Any]) -> tuple[Pose, Array]:
    """The motion's pose at times t (legcap.sources.motions) and the standing envelope."""
    phi = _crank_angle(t, s, motion["wander"])
    ranges = PedallingRanges(
        tuple(np.radians(s.hip_flexion_deg)), tuple(np.radians(s.knee_flexion_deg))
    )
    return GENERATORS[s.motion](t, phi, motion["tilt"], ranges), _envelope(t, s)


def _orientations(t: Array, s: SimulationSettings, motion: dict[str, Any]) -> tuple[Array, Array]:
    """True segment orientations `(len(t), 5, 4)` and knee flexion `(len(t), 2)` at times t."""
    q, angles = _orientations_and_angles(t, s, motion)
    return q, np.stack([angles[f"knee_flexion_{side}"] for side in SIDES], axis=1)


def _orientations_and_angles(
    t: Array, s: SimulationSettings, motion: dict[str, Any]
) -> tuple[Array, dict[str, Array]]:
    """True segment orientations `(len(t), 5, 4)` and the truth angles (rad, each `(len(t),)`):
    pelvis_yaw/pitch/roll and, per side, hip_flexion/abduction/rotation and knee_flexion/
    abduction/rotation (keys `<angle>_<side>`)."""
    pose, e = _joint_angles(t, s, motion)
    yaw = motion["heading"] + pose.pelvis_yaw * e
    if s.turn_deg != 0:
        yaw = yaw + _turn(t, s)
    pitch = pose.pelvis_pitch * e  # upright while standing
    roll = pose.pelvis_roll * e
    ez, ey, ex = np.eye(3)[2], np.eye(3)[1], np.eye(3)[0]
    q_p = quat.multiply(
        quat.multiply(quat.from_axis_angle(ez, yaw), quat.from_axis_angle(ey, pitch)),
        quat.from_axis_angle(ex, roll),
    )
    q = np.empty((t.size, 5, 4))
    q[:, 0] = q_p
    angles = {"pelvis_yaw": yaw, "pelvis_pitch": pitch, "pelvis_roll": roll}
    for side in SIDES:
        leg = {k: v * e for k, v in pose.legs.items() if k.endswith(side)}
        knee = leg[f"knee_flexion_{side}"]
        q_t = thigh_from_hip_angles(
            q_p, leg[f"hip_flexion_{side}"], leg[f"hip_abduction_{side}"],
            leg[f"hip_rotation_{side}"], side,
        )  # fmt: skip
        if f"knee_abduction_{side}" not in leg:  # a pure hinge
            leg[f"knee_abduction_{side}"] = leg[f"knee_rotation_{side}"] = np.zeros_like(knee)
            q_s = shank_from_knee_angle(q_t, knee)
        else:  # R_thighᵀ R_shank = R_y(flexion) R_z(ab/adduction) R_x(rotation), as kinematics
            q_s = quat.multiply(
                quat.multiply(
                    shank_from_knee_angle(q_t, knee),
                    quat.from_axis_angle(ez, leg[f"knee_abduction_{side}"]),
                ),
                quat.from_axis_angle(ex, leg[f"knee_rotation_{side}"]),
            )
        q[:, SEGMENTS.index(f"thigh_{side}")] = q_t
        q[:, SEGMENTS.index(f"shank_{side}")] = q_s
        angles |= leg
    return q, angles


def _body_rates(t: Array, s: SimulationSettings, motion: dict[str, Any]) -> Array:
    """Body-frame angular rate ω = 2·Im(q* ⊗ dq/dt) by a central difference (rad/s)."""
    dt = 1e-5
    qa, _ = _orientations(t - dt, s, motion)
    qb, _ = _orientations(t + dt, s, motion)
    q, _ = _orientations(t, s, motion)
    dq = (qb - qa) / (2 * dt)
    return 2.0 * quat.multiply(quat.conjugate(q), dq)[..., 1:]


def _small_rotations(v: Array) -> Array:
    """Rotation vectors `(..., 3)` (rad) → unit quaternions."""
    angle = np.linalg.norm(v, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.where(angle[..., None] > 0, v / angle[..., None], [1.0, 0.0, 0.0])
    return quat.from_axis_angle(axis, angle)


def _device_smoothing(q: Array, tau_s: float, rate_hz: float) -> Array:
    """A first-order low-pass of orientations q `(N, 5, 4)` along time (time constant tau_s):
    each output moves a fraction 1 − exp(−1/(rate·τ)) of the way to the new orientation, as a
    fused sensor's output trails its motion. The identity for tau_s ≤ 0."""
    if tau_s <= 0:
        return q
    alpha = 1.0 - np.exp(-1.0 / (rate_hz * tau_s))
    out = np.empty_like(q)
    out[0] = q[0]
    for i in range(1, q.shape[0]):  # N × 5 quaternions; steps are small, so a normalised lerp
        prev, cur = out[i - 1], q[i]
        cur = np.where(np.sum(prev * cur, axis=-1, keepdims=True) < 0, -cur, cur)
        v = prev + alpha * (cur - prev)
        out[i] = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return out


def simulate(s: SimulationSettings) -> Simulation:
    """Run the simulator (deterministic for a given `s`)."""
    N = round(s.seconds * s.rate_hz) if math.isfinite(s.seconds * s.rate_hz) else 0
    # Callers with a user's values check them first (legcap.cli.parser); these would break below.
    if N < 2 or not 0.0 <= s.loss < 1.0 or not 0.0 <= s.standing_s < s.seconds:
        raise ValueError("simulate: needs ≥ 2 ticks, loss in [0, 1) and 0 ≤ standing_s < seconds")
    if s.motion not in MOTIONS or not all(
        math.isfinite(v) and v >= 0 for v in (s.cycle_s, s.device_smoothing_s)
    ):
        raise ValueError(
            f"simulate: motion one of {', '.join(MOTIONS)}, cycle_s and device_smoothing_s ≥ 0"
        )
    if not math.isfinite(s.turn_deg) or (s.turn_deg != 0 and s.motion != "walking"):
        raise ValueError("simulate: turn_deg is finite, and only walking turns")
    rng = np.random.default_rng(s.seed)
    t = np.arange(N) / s.rate_hz
    motion = {
        "heading": rng.uniform(-np.pi, np.pi),
        "tilt": np.radians(rng.uniform(-5.0, 5.0)),
        "wander": (0.04 * rng.uniform(0.5, 1.0), rng.uniform(0, 2 * np.pi)),
    }
    q_true, angles = _orientations_and_angles(t, s, motion)
    flex = np.stack([angles[f"knee_flexion_{side}"] for side in SIDES], axis=1)
    omega = _body_rates(t, s, motion)

    # Straps: the sensor sits rotated by m⁻¹ on its segment (q_segment = q_sensor ⊗ m).
    mounting = np.tile([1.0, 0.0, 0.0, 0.0], (5, 1))
    if s.mounting_error_deg > 0:
        axes = rng.normal(size=(5, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        mounting = quat.from_axis_angle(axes, np.full(5, np.radians(s.mounting_error_deg)))
    q_sensor = quat.multiply(q_true, quat.conjugate(mounting))
    q_output = _device_smoothing(q_sensor, s.device_smoothing_s, s.rate_hz)
    omega_sensor = quat.rotate(mounting, omega)  # ω_sensor = R(m) ω_segment

    # Orientation errors: heading drift (world frame) and noise (sensor frame).
    drift_sd = np.radians(s.heading_drift_deg_per_sqrt_min) * np.sqrt(1.0 / (60.0 * s.rate_hz))
    heading = np.cumsum(rng.normal(0.0, drift_sd, (N, 5)), axis=0)
    q_drift = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), heading)
    a = np.exp(-1.0 / (s.rate_hz * s.correlated_noise_tau_s))
    shocks = rng.normal(0.0, np.radians(s.correlated_noise_deg) * np.sqrt(1 - a * a), (N, 5, 3))
    corr = np.empty_like(shocks)
    corr[0] = rng.normal(0.0, np.radians(s.correlated_noise_deg), (5, 3))
    for i in range(1, N):  # AR(1); N × 15 values, cheap
        corr[i] = a * corr[i - 1] + shocks[i]
    white = rng.normal(0.0, np.radians(s.orientation_noise_deg), (N, 5, 3))
    offsets = np.zeros(5)
    if s.heading_offset_deg > 0:  # each DOT's navigation frame turned about the vertical
        offsets = np.radians(rng.uniform(-s.heading_offset_deg, s.heading_offset_deg, 5))
        q_drift = quat.multiply(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), offsets), q_drift)
    q_meas = quat.multiply(quat.multiply(q_drift, q_output), _small_rotations(corr + white))
    q_meas = np.where(q_meas[..., :1] < 0, -q_meas, q_meas)  # the w ≥ 0 convention

    bias = rng.normal(0.0, s.gyro_bias_rad_s, (1, 5, 3))
    gyr = omega_sensor + bias + rng.normal(0.0, s.gyro_noise_rad_s, (N, 5, 3))
    received = rng.random((N, 5)) >= s.loss
    received[0] = True  # every sensor's file starts at the session start

    t0 = int(rng.integers(100_000_000, 2_000_000_000))
    time_us = t0 + np.round(t * 1e6).astype(np.int64)
    return Simulation(
        settings=s,
        time_us=time_us,
        q_true=q_true,
        omega_true=omega,
        q_meas=q_meas,
        gyr_meas=gyr,
        received=received,
        positions=joint_positions(q_true, s.body),
        knee_flexion=flex,
        cadence_rpm=np.gradient(_crank_angle(t, s, motion["wander"]), t)
        * 60
        / (2 * np.pi)
        * (_envelope(t, s) >= 1.0),
        mounting=mounting,
        heading_offset=offsets,
        angles=angles,
    )


def write_simulation(path: Path, sim: Simulation, config: Config | None = None) -> Path:
    """Write the simulation as a session folder with its reference truth."""
    s = sim.settings
    config = replace(config or Config(), rate_hz=s.rate_hz, body=s.body)
    sensors = {
        seg: SensorSamples(
            time_us=sim.time_us[sim.received[:, j]],
            quat=sim.q_meas[sim.received[:, j], j],
            gyr_rad_s=sim.gyr_meas[sim.received[:, j], j],
        )
        for j, seg in enumerate(SEGMENTS)
    }
    joints = ("knee_left", "knee_right", "ankle_left", "ankle_right")
    reference = Reference(
        time_us=sim.time_us,
        positions={j: sim.positions[:, JOINTS.index(j)] for j in joints},
        knee_flexion_deg={side: np.degrees(sim.knee_flexion[:, i]) for i, side in enumerate(SIDES)},
    )
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(s).items()}
    settings.pop("body")
    recording: dict[str, Any] = {
        "state": "complete",
        "source": "legcap simulate",
        "simulation": settings,
    }
    if s.mounting_error_deg > 0:  # the truth, for checking a calibration (config keeps identity)
        recording["true_mounting"] = [[float(v) for v in m] for m in sim.mounting]
    if s.heading_offset_deg > 0:
        recording["true_heading_offset_deg"] = [float(np.degrees(v)) for v in sim.heading_offset]
    return write_session(path, config, sensors, reference=reference, recording=recording)
