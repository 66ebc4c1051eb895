"""The clinician's Live view (app/dashboard/panels.py, readouts.py, names.py): anatomical words
only, large readouts with units, the affected side from the session's subject."""

import asyncio
import re
import shutil
import time
from typing import Any

import numpy as np
import pytest
import yaml

from legcap.bundled import DEMO_SESSION
from legcap.config import JOINTS, SEGMENTS
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import ProbeClient
from legcap.names import ANGLE_NAMES, JOINT_NAMES, SEGMENT_NAMES, code_name

TOKEN = "clinician-view-test-token"
CODE_NAMES = re.compile(r"_left|_right|\bknee_|\bhip_|\bankle_|\bthigh_|\bshank_")


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    """An operator's panel on the demo replay whose subject's affected side is the left."""
    folder = tmp_path_factory.mktemp("clinic") / "demo"
    shutil.copytree(DEMO_SESSION, folder)
    doc = yaml.safe_load((folder / "session.yaml").read_text())
    doc["recording"]["subject"] = {"id": "P-07", "affected_side": "left"}
    (folder / "session.yaml").write_text(yaml.safe_dump(doc))
    with BackgroundReplay(folder, token=TOKEN) as bg:

        async def connect() -> Any:
            url = f"ws://127.0.0.1:{bg.served.proxy.port}/?token={TOKEN}"
            async with ProbeClient(url) as client:
                deadline = time.monotonic() + 40
                while time.monotonic() < deadline:
                    await client.receive_for(0.3)
                    panels = list(bg.served.dashboard.panels.values())
                    if panels and "revolution" in panels[0].handles["readouts"].content:
                        return panels[0]  # pedalling is recognised after a few seconds
                raise AssertionError("no readouts in time")

        yield bg, asyncio.run(connect())


def _texts(container: Any) -> list[str]:
    """Every word a browser shows for the elements in a tab or folder (labels, hints, markdown,
    chart titles and series, dropdown options), recursively."""
    out: list[str] = []
    for child in container._children.values():
        for attr in ("label", "hint", "content", "title", "options"):
            value = getattr(child, attr, None)
            if isinstance(value, str):
                out.append(value)
            elif isinstance(value, tuple):
                out += [v for v in value if isinstance(v, str)]
        for series in getattr(child, "series", None) or ():
            out.append(series.get("label", ""))
        if hasattr(child, "_children"):
            out += _texts(child)
    return out


def test_the_live_view_is_the_first_tab_then_guided_session_then_engineering(panel):
    _, p = panel
    tabs = [p.handles[k]._label for k in ("tab_live", "tab_guided", "tab_engineering")]
    assert tabs == ["Live view", "Guided session", "Filter & signals"]
    assert p.handles["tab_live"]._parent._tab_handles[0] is p.handles["tab_live"]


def test_the_live_view_says_no_code_names(panel):
    _, p = panel
    texts = _texts(p.handles["tab_live"])
    assert any("thigh (hip to knee)" in t for t in texts)
    assert any(t.startswith("left knee flexion") for t in texts)  # the chart's series
    assert "Play / pause" in texts
    shown = [t for t in texts if CODE_NAMES.search(t)]
    assert shown == []


def test_the_readouts_show_both_knees_cadence_symmetry_and_units_with_the_affected_side(panel):
    _, p = panel
    text = p.handles["readouts"].content
    left = next(line for line in text.splitlines() if "Left knee flexion" in line)
    right = next(line for line in text.splitlines() if "Right knee flexion" in line)
    assert left.startswith("#") and right.startswith("#")  # headings: large
    assert "affected" in left and "affected" not in right
    assert re.search(r"ROM \d+°", text) and "rpm" in text and "%" in text
    assert "hip flexion" in text


def test_the_engineering_tab_holds_the_filter_statistics_and_traces(panel):
    _, p = panel
    texts = _texts(p.handles["tab_engineering"])
    for label in ("log10 G (process noise)", "log10 R (measurement noise)", "Save current values",
                  "Joint position in the pelvis frame (cm)", "Segment quaternion, raw vs filtered"):  # fmt: skip
        assert label in texts
    assert any("Table 1" in t for t in texts)
    assert "left knee" in texts  # the joint picker shows anatomical names …
    now = next(t for t in texts if t.startswith("**Now**"))  # … and so does the "Now" table
    assert "| left hip |" in now and "| right ankle |" in now and not CODE_NAMES.search(now)


def test_a_picked_anatomical_name_maps_back_to_its_code_name_and_nothing_else_does():
    assert [code_name(JOINT_NAMES[j], JOINT_NAMES) for j in JOINTS] == list(JOINTS)
    assert [code_name(SEGMENT_NAMES[s], SEGMENT_NAMES) for s in SEGMENTS] == list(SEGMENTS)
    assert ANGLE_NAMES["knee_flexion_left"] == "left knee flexion"
    assert JOINT_NAMES["ankle_right"] == "right ankle" and SEGMENT_NAMES["pelvis"] == "pelvis"
    for hostile in ("knee_left", "<b>left knee</b>", None, 3, ["left knee"]):
        assert code_name(hostile, JOINT_NAMES) is None


def test_the_letters_l_and_r_stand_beside_the_left_and_the_right_leg_facing_the_camera():
    from legcap.dashboard.scene import CAMERA_DIRECTION, LETTER_STROKES, side_letters

    strokes = side_letters()
    n_left = len(LETTER_STROKES["L"])
    left, right = strokes[:n_left], strokes[n_left:]
    # display frame: y is the subject's left (docs/conventions.md)
    assert (left[..., 1] > 0.2).all() and (right[..., 1] < -0.2).all()
    assert (strokes[..., 2] >= 0).all() and strokes[..., 2].max() > 0.1  # upright on the floor
    # each letter lies in a plane square to the camera's horizontal direction (readable)
    toward = np.array([CAMERA_DIRECTION[0], CAMERA_DIRECTION[1], 0.0])
    for letter in (left, right):
        along = (letter.reshape(-1, 3) - letter[0, 0]) @ toward
        assert np.allclose(along, 0.0, atol=1e-9)
