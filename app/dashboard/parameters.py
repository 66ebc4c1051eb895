"""The values an operator tunes from the dashboard: body lengths, the filter's noises; the
configuration they make (saved to YAML) and the whole-session scores they give (a replay with a
reference, recomputed on a worker thread after every change).

Any thread may call the setters; every value from a browser is checked by `controls` first and
the pipeline's setters are thread-safe.
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import legcap.dashboard.controls as controls
from legcap.alignment import align
from legcap.config import SIDES, BodyModel, Config, config_to_mapping, isotropic
from legcap.dashboard.context import DashboardContext
from legcap.errors import UserError
from legcap.formats.yamlfile import dump_yaml
from legcap.pipeline import Pipeline
from legcap.processing import process_session
from legcap.session_scores import SessionScores, score_session
from legcap.tuning import tune


class Parameters:
    """Body model and isotropic noises (G, R: per-tick variances) of the shown pipeline.

    `say(message)` reports a refused or clamped value; `changed()` runs after every change (the
    panels show the new values); `body_changed()` after a new body model (the scene redraws).
    """

    def __init__(
        self,
        say: Callable[[str | None], None],
        changed: Callable[[], None],
        body_changed: Callable[[], None],
    ) -> None:
        self._say, self._changed, self._body_changed = say, changed, body_changed
        self.same_both_legs = True
        self.scores: SessionScores | None = None
        self.last_rescore_s = float("nan")
        self._version = 0
        self._scoring = ThreadPoolExecutor(max_workers=1, thread_name_prefix="legcap-scoring")

    def attach(self, pipeline: Pipeline, context: DashboardContext) -> None:
        """Start from `pipeline`'s configuration (and score it when there is a reference)."""
        self.pipeline, self.ctx = pipeline, context
        cfg = pipeline.config
        self.body: BodyModel = cfg.body
        self.g = isotropic(cfg.filter.G)
        self.r = isotropic(cfg.filter.R)
        self.scores = None
        self._version += 1  # a queued rescoring of the previous pipeline is skipped
        self._rescore()

    def close(self) -> None:
        self._scoring.shutdown(wait=False, cancel_futures=True)

    # -- body ------------------------------------------------------------------------------------
    def set_length(self, kind: str, side: str, value_cm: object) -> None:
        """A thigh or shank length (cm, from a slider); both sides while `same_both_legs`."""
        limits = controls.THIGH if kind == "thigh" else controls.SHANK
        numeric = isinstance(value_cm, int | float) and not isinstance(value_cm, bool)
        value, message = limits.clamp(value_cm / 100 if numeric else value_cm)  # type: ignore[operator]
        self._say(message)
        if value is None:
            self._changed()
            return
        sides = SIDES if self.same_both_legs else (side,)
        lengths = dict(getattr(self.body, f"{kind}_length_m"))
        for s in sides:
            lengths[s] = value
        self._apply_body(replace(self.body, **{f"{kind}_length_m": lengths}))

    def set_height(self, height_m: object) -> None:
        """Every length from a body height (m), Winter's proportions (controls.body_from_height)."""
        value, message = controls.HEIGHT.clamp(height_m)
        self._say(message)
        if value is not None:
            self._apply_body(controls.body_from_height(value, self.body))
        else:
            self._changed()

    def _apply_body(self, body: BodyModel) -> None:
        self.body = body
        self.pipeline.set_body(body)
        self._body_changed()
        self._changed()
        self._rescore()

    # -- noise -----------------------------------------------------------------------------------
    def set_noise(self, which: str, log10_value: object) -> None:
        """G or R from a slider that moves log10 of the per-tick variance."""
        limits = controls.G_LIMITS if which == "G" else controls.R_LIMITS
        raw = log10_value
        if isinstance(raw, int | float) and not isinstance(raw, bool) and math.isfinite(raw):
            raw = 10.0 ** float(raw)
        value, message = limits.clamp(raw)
        self._say(message)
        if value is None:
            self._changed()
            return
        if which == "G":
            self.g = value
            self.pipeline.set_noise(G=value)
        else:
            self.r = value
            self.pipeline.set_noise(R=value)
        self._changed()
        self._rescore()

    def tune_noise(self) -> str:
        """G and R tuned from the replayed session (legcap.tuning), applied."""
        if self.ctx.recordings is None:
            raise UserError("tune: only a replayed session can be tuned from")
        cfg = self.current_config()
        aligned = align(self.ctx.recordings, cfg)
        result = tune(aligned, self.g, self.r, cfg.filter.max_gap_s, mountings=cfg.mountings())
        self.g, self.r = result.g, result.r
        self.pipeline.set_noise(G=result.g, R=result.r)
        self._changed()
        self._rescore()
        return f"G = {result.g:.3g}, R = {result.r:.3g} ({result.evaluations} filter runs)"

    # -- the configuration -----------------------------------------------------------------------
    def current_config(self) -> Config:
        """The configuration as the dashboard shows it (live: with the sensors' addresses)."""
        cfg = self.pipeline.config
        cfg = replace(cfg, body=self.body, filter=replace(cfg.filter, G=self.g, R=self.r))
        if self.ctx.live is not None:
            mapping = self.ctx.live.mapping()
            sensors = {
                seg: replace(sc, address=mapping.get(seg, sc.address))
                for seg, sc in cfg.sensors.items()
            }
            cfg = replace(cfg, sensors=sensors)
        return cfg

    def save_config(self, path_text: object) -> str:
        """Write the current values to a new YAML file in the data folder's `configs/` (a bare
        name; a time stamp when empty; never over an existing file)."""
        path = self.ctx.data.config_file(path_text, warn=self._say)
        mapping = config_to_mapping(self.current_config(), in_session=False)
        body = io.StringIO()
        dump_yaml(mapping, body)  # quotes text that would read back as a number
        text = "# legcap configuration saved from the dashboard\n" + body.getvalue()
        try:
            with open(path, "x", encoding="utf-8") as fh:
                fh.write(text)
        except FileExistsError:
            raise UserError(f"save: {path} already exists; choose a new name") from None
        except OSError as exc:
            raise UserError(f"save: {path}: {exc.strerror or exc}") from None
        return str(path)

    # -- whole-session scores (replay with a reference) ------------------------------------------
    def _rescore(self) -> None:
        recordings, reference = self.ctx.recordings, self.ctx.reference
        if reference is None or recordings is None:
            return
        self._version += 1
        version, cfg = self._version, self.current_config()

        def work() -> None:
            if version != self._version:
                return  # a newer change is queued: skip this one
            t = time.perf_counter()
            scores = score_session(process_session(recordings, cfg), reference)
            self.scores = scores
            self.last_rescore_s = time.perf_counter() - t

        self._scoring.submit(work)
