"""Score a processed session against its reference the way the paper does.

`evaluate` runs the batch data path (`legcap.processing`) and gives the paper's Table 1 against
the session's reference: per joint and axis RMSE (cm) before (raw quaternions) and after
filtering — smoothed or causal as the config says (`Evaluation.estimate`) — the 90th percentile of
the 3-D error, and knee flexion RMSE (degrees).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from legcap.alignment import AlignedStreams
from legcap.config import JOINTS, SEGMENTS, SIDES, Config, Noise
from legcap.formats.dotcsv import SensorRecording
from legcap.formats.session import REFERENCE_JOINTS, Reference, Session
from legcap.kinematics import BLOCK_TICKS, knee_flexion
from legcap.processing import (
    CAUSAL,
    ProcessedSession,
    Progress,
    process_session,
    read_recordings,
)
from legcap.statistics import percentile_error, rmse, rmse_per_axis
from legcap.stream import near_origin
from legcap.types import Array, IntArray

#: The seed paper's Table 1: joint position RMSE (cm) per axis X, Y, Z, before → after filtering.
PAPER_TABLE1: dict[str, dict[str, tuple[float, float, float]]] = {
    "knee_right": {"before": (3.4887, 1.4524, 0.45817), "after": (1.9565, 1.2612, 0.18342)},
    "ankle_right": {"before": (3.3338, 1.5993, 4.1668), "after": (1.9025, 0.97097, 1.3026)},
    "knee_left": {"before": (3.7244, 0.71415, 0.2622), "after": (0.7424, 0.6598, 0.12884)},
    "ankle_left": {"before": (3.2437, 1.4911, 6.1471), "after": (0.95625, 0.90548, 2.1697)},
}

#: Sensors each scored joint depends on.
JOINT_SENSORS = {
    f"{kind}_{side}": ("pelvis", f"thigh_{side}") + ((f"shank_{side}",) if kind == "ankle" else ())
    for kind in ("knee", "ankle")
    for side in SIDES
}


@dataclass(frozen=True)
class Evaluation:
    """The paper's measures for one session and one (G, R)."""

    samples: int
    G: Noise
    R: Noise
    frames_scored: dict[str, int]
    rmse_cm: dict[str, dict[str, list[float]]]
    p90_cm: dict[str, dict[str, float]]
    knee_flexion_rmse_deg: dict[str, dict[str, float]] | None
    estimate: str = CAUSAL  # "after" is this estimate (legcap.processing.SMOOTHED / CAUSAL)

    def to_json(self) -> dict[str, Any]:
        def noise(v: Noise) -> float | list[float]:
            return list(v) if isinstance(v, tuple) else v

        out: dict[str, Any] = {
            "samples": self.samples,
            "estimate": self.estimate,
            "G": noise(self.G),
            "R": noise(self.R),
            "frames_scored": self.frames_scored,
            "rmse_cm": self.rmse_cm,
            "p90_cm": self.p90_cm,
        }
        if self.knee_flexion_rmse_deg is not None:
            out["knee_flexion_rmse_deg"] = self.knee_flexion_rmse_deg
        return out

    def table(self, *, with_paper: bool = False) -> str:
        """Text laid out like the paper's Table 1 (plus the p90 and knee-flexion rows)."""
        names = {
            "knee_right": "Right knee", "ankle_right": "Right ankle",
            "knee_left": "Left knee", "ankle_left": "Left ankle",
        }  # fmt: skip
        head = f"{'Position':<12} {'Axis':<4} {'Before filtering':>17} {'After filtering':>16} {'Change':>7}"
        if with_paper:
            head += f"   {'paper: before → after':>22}"
        lines = [
            "Three-dimensional joint position RMSE before and after filtering (cm)",
            f"after: {self.estimate}",
            head,
            "-" * len(head),
        ]
        for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
            before, after = self.rmse_cm[joint]["before"], self.rmse_cm[joint]["after"]
            for i, axis in enumerate("XYZ"):
                label = names[joint] if i == 0 else ""
                change = 100 * (after[i] - before[i]) / before[i] if before[i] > 0 else float("nan")
                row = f"{label:<12} {axis:<4} {before[i]:>17.4f} {after[i]:>16.4f} {change:>6.0f}%"
                if with_paper:
                    pb, pa = PAPER_TABLE1[joint]["before"][i], PAPER_TABLE1[joint]["after"][i]
                    row += f"   {pb:>10.4f} → {pa:<9.4f}"
                lines.append(row)
        lines.append("")
        lines.append("90th percentile of the 3-D joint error (cm; the error CDF read at 0.9)")
        for joint in ("knee_right", "ankle_right", "knee_left", "ankle_left"):
            p = self.p90_cm[joint]
            lines.append(
                f"{names[joint]:<12} {p['before']:>22.4f} {p['after']:>16.4f}"
                f"   ({self.frames_scored[joint]} frames)"
            )
        if self.knee_flexion_rmse_deg:
            lines.append("")
            lines.append("Knee flexion RMSE (degrees; 0° = straight leg)")
            for side in SIDES:
                k = self.knee_flexion_rmse_deg[side]
                lines.append(
                    f"{side.capitalize() + ' knee':<12} {k['before']:>22.4f} {k['after']:>16.4f}"
                )
        return "\n".join(lines)


def _knee_flexion_at(q: Array, ticks: IntArray, thigh: int, shank: int) -> Array:
    """Knee flexion (rad) at `ticks` from `(N, 5, 4)` segment orientations, a block at a time."""
    out = np.empty(ticks.size)
    for first in range(0, ticks.size, BLOCK_TICKS):
        kb = ticks[first : first + BLOCK_TICKS]
        out[first : first + kb.size] = knee_flexion(q[kb, thigh], q[kb, shank])
    return out


def reference_ticks(reference: Reference, aligned: AlignedStreams, origin: int) -> IntArray:
    """Tick index of each reference row (−1 where it matches no tick)."""
    t = near_origin(reference.time_us, origin).astype(float)
    k = aligned.tick_of(t)
    tick_time = aligned.t0_us + k * aligned.period_s * 1e6
    ok = (k >= 0) & (k < aligned.n_ticks) & (np.abs(t - tick_time) <= 0.5 * aligned.period_s * 1e6)
    return np.where(ok, k, -1)


def evaluate(
    session: Session,
    config: Config | None = None,
    progress: Progress | None = None,
    recordings: dict[str, SensorRecording] | None = None,
    warn: Progress | None = None,
    run: ProcessedSession | None = None,
    reference: Reference | None = None,
) -> Evaluation:
    """Score a session that has a reference; `config` overrides the session's (e.g. G, R).

    `run`: the session already through the data path with `config`, so that a caller that has
    one (the report) does not run the filter again; else `recordings` (read when None) go
    through it. `reference`: the session's, when the caller has read it."""
    from legcap.errors import UserError

    config = config or session.config
    reference = reference or session.read_reference()
    if reference is None:
        raise UserError(
            f"{session.path}: has no reference (session.yaml: reference), nothing to score"
        )
    if run is None:
        run = process_session(
            recordings or read_recordings(session, progress, warn), config, progress
        )
    ticks = reference_ticks(reference, run.aligned, run.clock_origin_us)
    has_ref = ticks >= 0
    k = ticks[has_ref]
    frames: dict[str, int] = {}
    rmse_cm: dict[str, dict[str, list[float]]] = {}
    p90: dict[str, dict[str, float]] = {}
    scored, truth = {}, {}
    for joint in REFERENCE_JOINTS:
        needed = [SEGMENTS.index(s) for s in JOINT_SENSORS[joint]]
        scored[joint] = np.all(run.accepted[k][:, needed], axis=1)
        truth[joint] = reference.positions[joint][has_ref][scored[joint]]
        frames[joint] = int(scored[joint].sum())
        rmse_cm[joint], p90[joint] = {}, {}
    # One estimate's positions at a time, only at the reference's ticks: 31 MB on 1 h, not 124.
    for stage in ("before", "after"):
        positions = run.positions_at(k, raw=stage == "before")
        for joint in REFERENCE_JOINTS:
            estimate = positions[scored[joint], JOINTS.index(joint)]
            rmse_cm[joint][stage] = [float(v) for v in 100 * rmse_per_axis(estimate, truth[joint])]
            p90[joint][stage] = 100 * percentile_error(estimate, truth[joint])
        del positions
    flex = None
    if all(side in reference.knee_flexion_deg for side in SIDES):
        flex = {}
        for side in SIDES:
            t_i, s_i = SEGMENTS.index(f"thigh_{side}"), SEGMENTS.index(f"shank_{side}")
            scored = run.accepted[k, t_i] & run.accepted[k, s_i]
            kk = k[scored]
            truth = reference.knee_flexion_deg[side][has_ref][scored]
            est = {
                name: np.degrees(_knee_flexion_at(q, kk, t_i, s_i))
                for name, q in (("before", run.q_raw), ("after", run.q_filtered))
            }
            flex[side] = {name: rmse(v, truth) for name, v in est.items()}
    return Evaluation(
        samples=run.aligned.n_ticks,
        G=config.filter.G,
        R=config.filter.R,
        frames_scored=frames,
        rmse_cm=rmse_cm,
        p90_cm=p90,
        knee_flexion_rmse_deg=flex,
        estimate=run.estimate,
    )
