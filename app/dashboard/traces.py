"""The last minute of frames, for the trace charts and the pedalling line."""

from __future__ import annotations

import threading

import numpy as np
from numpy.typing import NDArray

from legcap.pipeline import PipelineFrame
from legcap.types import Array

TRACE_CAPACITY_S = 60.0


class TraceWindow:
    """The last `capacity` frames for the charts (ring buffer, SI units)."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.n, self.head = capacity, 0, 0
        self.t = np.zeros(capacity)
        self.q_raw = np.zeros((capacity, 5, 4))
        self.q_f = np.zeros((capacity, 5, 4))
        self.p_raw = np.zeros((capacity, 6, 3))
        self.p_f = np.zeros((capacity, 6, 3))
        self.p_ref = np.full((capacity, 6, 3), np.nan)
        # knee flexion L, R; hip flexion L, R; hip abduction L, R (rad): pedalling.ANGLES first
        self.angles = np.zeros((capacity, 6))
        self.lock = threading.Lock()

    def append(self, f: PipelineFrame, ref: Array | None) -> None:
        """One frame and the reference's positions `(6, 3)` at its tick (m), or None."""
        with self.lock:
            i = self.head
            self.t[i] = f.time_s
            self.q_raw[i], self.q_f[i] = f.q_raw, f.q_filtered
            self.p_raw[i], self.p_f[i] = f.positions_raw, f.positions_filtered
            self.p_ref[i] = np.nan if ref is None else ref
            a = f.angles
            self.angles[i] = (
                a["knee_flexion_left"], a["knee_flexion_right"],
                a["hip_flexion_left"], a["hip_flexion_right"],
                a["hip_abduction_left"], a["hip_abduction_right"],
            )  # fmt: skip
            self.head = (i + 1) % self.capacity
            self.n = min(self.n + 1, self.capacity)

    def clear(self) -> None:
        with self.lock:
            self.n = self.head = 0

    def last(self, seconds: float, rate_hz: float) -> NDArray[np.int_]:
        """Ring indices of the last `seconds`, oldest first."""
        with self.lock:
            m = min(self.n, max(2, int(seconds * rate_hz)))
            return (self.head - m + np.arange(m)) % self.capacity
