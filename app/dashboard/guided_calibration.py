"""The guided calibration an operator runs from the dashboard, as a state machine fed frames.

    idle → countdown → standing (record) → computed → [countdown → functional (record) → computed]
         → applied

Start a step with `start`; every frame goes to `feed` (only recorded while a step records);
`tick` (about 10 times a second) moves the countdown on, ends a step after its duration and
computes the calibration (legcap.calibration) from the frames recorded; `apply` hands the result
to the pipeline. `status` is the line the panels show, `progress` the share of a step recorded.
A standing pose in which the subject moved is refused with the reason, and the step is ready to
be started again. Times are the host's monotonic clock (s).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from legcap import quaternion as quat
from legcap.calibration import Calibration, calibrate
from legcap.errors import UserError
from legcap.session_index import SessionEntry
from legcap.types import Array

#: Seconds: the countdown before a step, the standing pose, the functional bout (pedalling,
#: walking, seated knee extensions: any motion in which the knees bend like hinges).
COUNTDOWN_S, STANDING_S, FUNCTIONAL_S = 3.0, 3.0, 10.0
#: A step with fewer frames than this fails (half a second at 60 Hz).
MIN_FRAMES = 30
STEPS = ("standing", "functional")
#: Older names of the steps.
_ALIASES = {"pedalling": "functional"}


class CalibrationFrame(Protocol):
    """What a calibration reads from a frame (legcap.pipeline.PipelineFrame has it)."""

    @property
    def q_sensor(self) -> Array:
        """`(5, 4)` the sensors' own quaternions, NaN where missing."""
        ...

    @property
    def omega(self) -> Array:
        """`(5, 3)` the sensors' angular velocity (rad/s), NaN where missing."""
        ...

    @property
    def time_s(self) -> float: ...


@dataclass(frozen=True)
class RecordedStep:
    """One step's frames: q `(M, 5, 4)`, omega `(M, 5, 3)` (rad/s), span_s (first, last) in
    stream time (s)."""

    q: Array
    omega: Array
    span_s: tuple[float, float]


class GuidedCalibration:
    """A countdown, then the frames of a standing pose and, optionally, of a functional bout; the
    result waits for `apply`."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.timing = (COUNTDOWN_S, STANDING_S, FUNCTIONAL_S)  # s: countdown, standing, functional
        self.phase = (
            "idle"  # idle | countdown-standing | standing | countdown-functional | functional
        )
        self.until = 0.0
        self.q: list[Array] = []
        self.w: list[Array] = []
        self.t: list[float] = []
        self.standing: RecordedStep | None = None
        self.functional: RecordedStep | None = None
        self.result: Calibration | None = None
        self.status = "Not calibrated in this run."
        self.applied = False  # a result went to the pipeline in this run
        self.finished: SessionEntry | None = None  # the last recording stopped in this run
        self.subject = ""  # its subject's pseudonym
        self.progress_text = ""  # the subject's progress after it (markdown)
        self.summarising = False  # the stopped recording is being summarised
        self.record_problem = ""  # why the last Start recording was refused (plain text)
        self._began = 0.0  # when the step that records now began (host clock, s)

    def start(self, step: str) -> str:
        """Begin the countdown of "standing" or "functional" (after a standing pose; "pedalling"
        is its older name)."""
        step = _ALIASES.get(step, step)
        if step not in STEPS:
            raise UserError(f"calibration: unknown step {step!r}")
        if step == "functional" and self.standing is None:
            raise UserError("calibration: do the standing pose first")
        self.phase, self.until = f"countdown-{step}", self.clock() + self.timing[0]
        what = (
            "Stand still, legs straight, facing forward"
            if step == "standing"
            else "Bend and straighten the knees (pedal, walk or extend them)"
        )
        self.status = f"{what}: starting in {self.timing[0]:.0f} s …"
        return self.status

    def progress(self) -> float:
        """The share (0–1) of the step that records now (0 outside a recording step)."""
        if self.phase not in STEPS:
            return 0.0
        length = self.until - self._began
        return min(1.0, max(0.0, (self.clock() - self._began) / length)) if length > 0 else 1.0

    def feed(self, frame: CalibrationFrame) -> None:
        """Keep the frame while a step records (the pipeline's loop calls this for every frame)."""
        if self.phase in STEPS:
            self.q.append(frame.q_sensor)
            self.w.append(frame.omega)
            self.t.append(frame.time_s)

    def tick(self) -> None:
        """Move the countdown on, end a step after its duration and compute the result."""
        now = self.clock()
        if self.phase.startswith("countdown-"):
            step = self.phase.split("-", 1)[1]
            if now < self.until:
                self.status = f"{self.status.split(':')[0]}: starting in {self.until - now:.0f} s …"
                return
            self.phase = step
            self.until = now + self.timing[1 if step == "standing" else 2]
            self._began = now
            self.q, self.w, self.t = [], [], []
            self.status = f"{'Standing still' if step == 'standing' else 'Moving'}: recording …"
        elif self.phase in STEPS and now >= self.until:
            step, self.phase = self.phase, "idle"
            if len(self.q) < MIN_FRAMES:
                self.status = f"✗ Failed: only {len(self.q)} frames arrived during the {step} step."
                return
            data = RecordedStep(np.array(self.q), np.array(self.w), (self.t[0], self.t[-1]))
            if step == "standing":
                self.standing, self.functional = data, None
            else:
                self.functional = data
            self._compute()
        elif self.phase in STEPS:
            self.status = f"{self.phase.capitalize()}: recording, {self.until - now:.0f} s left …"

    def _compute(self) -> None:
        assert self.standing is not None
        q, w = self.standing.q, self.standing.omega
        gyro = w if np.isfinite(w).any() else None
        try:
            if self.functional is not None:
                fn = self.functional
                self.result = calibrate(
                    q, gyro, q_functional=fn.q, omega_functional=fn.omega,
                    rate_hz=_rate_hz(fn),
                )  # fmt: skip
            else:
                self.result = calibrate(q, gyro)
        except UserError as exc:
            self.result = None
            message = str(exc)
            if "moved during the standing pose" in message:
                # Nothing of this pose is kept: the next Stand still starts from scratch.
                self.standing = None
                self.status = f"✗ Refused, the subject moved: {message.split(': ', 1)[-1]}"
                self.status += ". Ready: press Stand still again."
            else:
                self.status = f"✗ Failed: {exc}"
            return
        worst = max(
            float(np.degrees(quat.angle_between(m, [1.0, 0.0, 0.0, 0.0])))
            for m in self.result.mounting
        )
        self.status = (
            f"✓ Passed: forward from {self.result.forward_from}; the straps sit up to {worst:.0f}° "
            "off their segments. Press Apply."
            + ("" if self.functional else " (Optional: the functional step refines the heading.)")
        )
        if self.result.functional_motion:
            self.status += (
                f" Motion seen: {self.result.functional_motion} (knee axes within "
                f"±{self.result.axis_se_deg:.1f}°)."
            )
        if self.result.heading_note:
            self.status += f" Note: {self.result.heading_note}."
        if self.result.warning:
            self.status += f" ⚠ {self.result.warning}."

    def apply(self, set_calibration: Callable[[dict[str, Any]], None], recording: bool) -> str:
        """Hand the result to `set_calibration` (the pipeline's); `recording`: whether it goes
        into a recording's calibrations."""
        if self.result is None or self.standing is None:
            raise UserError("calibration: nothing to apply (calibrate first)")
        functional = self.functional.span_s if self.functional else None
        set_calibration(self.result.to_mapping(self.standing.span_s, functional))
        self.applied = True
        kept = (
            "into the recording's calibrations" if recording else "to this run (record to keep it)"
        )
        self.status = f"Applied {kept}."
        return self.status


def _rate_hz(step: RecordedStep) -> float:
    """The frames' rate (Hz) from their span; 60 Hz when the span says nothing."""
    first, last = step.span_s
    n = step.q.shape[0]
    return (n - 1) / (last - first) if last > first and n > 1 else 60.0
