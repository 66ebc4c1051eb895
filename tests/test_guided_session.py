"""The guided session's steps without a browser: which step is current, what each says, the
calibration's result in words, the finished recording's summary, and the bundled session made
for it (recordings/sim_guided_40s)."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from conftest import FakeClock
from legcap.calibration import Calibration
from legcap.config import SEGMENTS
from legcap.dashboard.access import OPERATOR, VIEWER
from legcap.dashboard.guided_calibration import GuidedCalibration
from legcap.dashboard.guided_panel import _start_step, finish_link, report_link
from legcap.dashboard.guided_session import (
    GuidedInputs,
    calibration_words,
    current_step,
    finish_text,
    sensors_text,
    step_texts,
    warnings,
)
from legcap.errors import UserError
from legcap.session_index import SessionEntry
from legcap.sources.simulator import SimulationSettings, simulate

ROOT = Path(__file__).resolve().parent.parent
GUIDED = ROOT / "recordings" / "sim_guided_40s"


@pytest.fixture(scope="module")
def crooked():
    """Straps 20° off their segments: 6 s standing, then pedalling."""
    return simulate(SimulationSettings(seconds=20, seed=3, standing_s=6.0, mounting_error_deg=20.0))


def _inputs(cal, live=None, recording=None, finished=None) -> GuidedInputs:
    return GuidedInputs(calibration=cal, live=live, recording=recording, finished=finished)


def _record_step(cal: GuidedCalibration, clock: FakeClock, sim, start_s: float) -> list[float]:
    """Through the countdown, then the step's frames from `start_s`; the progress seen."""
    rate = sim.settings.rate_hz
    step = cal.phase.split("-", 1)[1]
    clock.now += cal.timing[0]
    cal.tick()
    seen = []
    first = round(start_s * rate)
    for i in range(first, first + round(cal.timing[1 if step == "standing" else 2] * rate)):
        cal.feed(SimpleNamespace(q_sensor=sim.q_meas[i], omega=sim.gyr_meas[i], time_s=i / rate))
        clock.now += 1.0 / rate
        if i % 30 == 0:
            cal.tick()
            seen.append(cal.progress())
    clock.now += 0.1
    cal.tick()
    return seen


def test_the_steps_walk_from_calibrating_to_recording_and_say_the_straps_angles(crooked):
    clock = FakeClock(50.0)
    cal = GuidedCalibration(clock)
    cal.timing = (1.0, 3.0, 8.0)
    assert current_step(_inputs(cal)) == "calibrate"  # a replay: nothing to do for the sensors
    assert "press Stand still" in step_texts(_inputs(cal), Path("/data/sessions"))["calibrate"][0]
    cal.start("standing")
    seen = _record_step(cal, clock, crooked, start_s=1.0)
    assert seen == sorted(seen) and 0.0 < seen[0] < 0.5 < seen[-1] <= 1.0
    assert cal.result is not None and current_step(_inputs(cal)) == "calibrate"
    now, found = step_texts(_inputs(cal), Path("/data/sessions"))["calibrate"]
    assert "press Move and pedal" in now and "8 s" in now
    assert "left thigh strap" in found and "Forward taken from the pelvis sensor" in found

    cal.start("functional")
    _record_step(cal, clock, crooked, start_s=8.0)
    words = calibration_words(cal.result)
    # The legs' straps as the simulator put them (the pelvis strap's yaw is not observable).
    true_deg = np.degrees(2 * np.arccos(np.clip(np.abs(crooked.mounting[:, 0]), 0, 1)))
    for seg, side_words in (("thigh_left", "left thigh"), ("shank_right", "right shank")):
        found_deg = float(words[0].split(f"{side_words} strap ")[1].split("°")[0])
        assert abs(found_deg - true_deg[SEGMENTS.index(seg)]) <= 3.0, words
    assert not any("pelvis sensor's x-axis" in w for w in words), words
    assert any(w.startswith("Motion seen: pedalling") for w in words), words
    assert not [w for w in words if w.startswith("⚠")], words
    entries: list[dict] = []
    cal.apply(entries.append, recording=False)
    assert cal.applied and current_step(_inputs(cal)) == "record"
    assert current_step(_inputs(cal, recording="/data/sessions/s1")) == "record"
    done = SessionEntry("s1", Path("/data/sessions/s1"), "ok", duration_s=12.0, cadence_rpm=61.0,
                        knee_rom_rad={"left": math.radians(80), "right": math.radians(78)})  # fmt: skip
    assert current_step(_inputs(cal, finished=done)) == "finish"
    assert finish_text(None, pending=True) == "Summarising the recording …"
    text = finish_text(done, "Progress of P01: 2 session(s)")
    assert "s1: 12 s" in text and "pedalling at 61 rpm" in text
    assert "left knee flexion ROM 80°" in text and "right knee flexion ROM 78°" in text
    assert "Progress of P01" in text


def test_moving_while_standing_is_refused_with_the_reason_and_the_step_is_ready_again(crooked):
    clock = FakeClock(50.0)
    cal = GuidedCalibration(clock)
    cal.timing = (0.5, 2.0, 8.0)
    cal.start("standing")
    _record_step(cal, clock, crooked, start_s=10.0)  # pedalling, not standing
    assert cal.phase == "idle" and cal.result is None and cal.standing is None
    assert cal.status.startswith("✗ Refused, the subject moved:"), cal.status
    now, found = step_texts(_inputs(cal), Path("/d"))["calibrate"]
    assert "press Stand still" in now
    assert "moved during the standing pose" in found
    # The code's segment names become a clinician's words.
    assert not any(seg in found for seg in SEGMENTS), found


def test_implausible_calibrations_are_flagged():
    def turned(deg: float) -> list[float]:
        return [math.cos(math.radians(deg) / 2), math.sin(math.radians(deg) / 2), 0.0, 0.0]

    mounting = np.array([turned(5), turned(70), turned(10), turned(10), turned(10)])
    result = Calibration(mounting=mounting, forward=np.array([1.0, 0, 0]), forward_from="pelvis",
                         motion={}, axis_se_deg=2.5, functional_motion="walking")  # fmt: skip
    found = warnings(result)
    assert len(found) == 2, found
    assert "left thigh strap sits 70° off its segment" in found[0]
    assert "uncertain by 2.5°" in found[1]
    words = calibration_words(result)
    assert "pelvis strap 5° from the segment" in words[0]
    assert words[1] == "Headings: the sensors share one heading (no turn needed)."


def test_the_sensors_step_names_the_missing_dots_and_is_current_until_they_are_found():
    health = [
        SimpleNamespace(
            segment=seg,
            address=f"D4:22:CD:00:00:0{i}",
            connected=seg != "shank_left",
            battery_percent=None if seg == "pelvis" else 80,
        )
        for i, seg in enumerate(SEGMENTS)
    ]
    text = sensors_text(health)
    assert text.startswith("**Missing:** left shank.")
    assert "| left shank | D4:22:CD:00:00:03 | **no** | 80 % |" in text
    assert "| pelvis | D4:22:CD:00:00:00 | yes | ? |" in text
    cal = GuidedCalibration(FakeClock(50.0))
    assert current_step(_inputs(cal, live=health)) == "sensors"
    health[3].connected = True
    assert sensors_text(health).startswith("**Found:** all five DOTs.")
    assert current_step(_inputs(cal, live=health)) == "calibrate"
    assert "the sensors are the recording's" in sensors_text(None)


def test_texts_escape_what_comes_from_files_and_browsers():
    cal = GuidedCalibration(FakeClock(50.0))
    texts = step_texts(_inputs(cal, recording="/data/sessions/<b>x*"), Path("/d"))
    assert "&lt;b&gt;x\\*" in texts["record"][0]
    broken = SessionEntry("a_b", Path("/d/a_b"), "broken", problem="<i>bad")
    assert finish_text(broken) == "a\\_b: &lt;i&gt;bad"
    assert (
        report_link("x)(y [z]") == "[Open the report of this session](reports/x%29%28y%20%5Bz%5D)"
    )


def test_a_refused_start_is_said_on_the_record_step_escaped():
    cal = GuidedCalibration(FakeClock(50.0))
    inputs = replace(_inputs(cal), record_problem="session name: expected a bare name, got 'a/<b>'")
    now = step_texts(inputs, Path("/d"))["record"][0]
    assert now.startswith("**✗ Not started:** session name: expected a bare name")
    assert "&lt;b&gt;" in now and "<b>" not in now
    assert "Not started" not in step_texts(_inputs(cal), Path("/d"))["record"][0]


def test_a_calibration_step_is_refused_on_a_replay_that_has_ended():
    """Issue 15 trial: on a replay that had ended, the countdown ran and failed with "only 0
    frames arrived", and nothing said why. A paused replay may be played during the countdown."""
    cal = GuidedCalibration(FakeClock(50.0))
    replay = SimpleNamespace(ended=True, paused=False)
    d = SimpleNamespace(ctx=SimpleNamespace(replay=replay), calibration=cal)
    with pytest.raises(UserError, match="the replay has ended; to play it again"):
        _start_step(d, "standing")
    assert cal.phase == "idle"
    replay.ended, replay.paused = False, True
    assert _start_step(d, "standing").startswith("Stand still")


def test_the_bundled_guided_session_is_what_its_readme_command_writes(tmp_path):
    readme = (GUIDED / "README.md").read_text()
    command = readme.split("`legcap simulate ")[1].split("`")[0].split()
    assert command[0] == "recordings/sim_guided_40s"
    out = tmp_path / "again"
    subprocess.run(
        [sys.executable, "-m", "legcap", "simulate", str(out), *command[1:], "--quiet"],
        check=True, cwd=ROOT,
    )  # fmt: skip

    def strip(p: Path) -> list[str]:  # everything but the write time
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("StartTime")]

    for name in [f"{seg}.csv" for seg in SEGMENTS] + ["reference.csv"]:
        assert strip(out / name) == strip(GUIDED / name), name
    bundled, again = (yaml.safe_load((f / "session.yaml").read_text()) for f in (GUIDED, out))
    assert again["recording"]["simulation"] == bundled["recording"]["simulation"]
    assert again["recording"]["true_mounting"] == bundled["recording"]["true_mounting"]
    assert bundled["recording"]["simulation"]["standing_s"] == 6.0
    assert bundled["recording"]["simulation"]["mounting_error_deg"] == 20.0


def test_only_an_operator_gets_the_link_to_the_new_sessions_report():
    """Regression (issue 14 trial): a viewer's link answered 404 (viewers may open the replayed
    session's report only)."""
    done = SessionEntry("s1", Path("/data/sessions/s1"), "ok", duration_s=12.0)
    assert finish_link(done, OPERATOR) == report_link("s1")
    assert finish_link(done, VIEWER) == ""
    assert finish_link(SessionEntry("s2", Path("/d/s2"), "broken", problem="bad"), OPERATOR) == ""
