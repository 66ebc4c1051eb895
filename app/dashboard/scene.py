"""The 3-D scene every browser shares: the floor grid and the legs as viser scene nodes.

Display frame (docs/conventions.md): gravity up, pelvis heading forward — frame-C positions
rotated by the pelvis orientation without its heading, lifted so that a straight leg stands on
the floor grid. Filtered skeleton solid, raw one faint, the reference (when the session has one)
green. An arrow on the floor points the way the subject faces (+x: the heading is taken out, so
it never turns), and a letter L and R stands on the floor beside each leg. The letters are drawn
as line strokes, not viser scene labels: with a label in the scene the page's 3-D view stayed
blank in headless Chromium (its text renderer fetches a font from the network, which a clinic PC
offline does not reach either).

Framing: the pelvis is drawn at a fixed place ([0, 0, lift], lift ≈ 1 m), so a fixed camera keeps
the legs framed whatever the subject does (the floor grid is not what it frames). The camera
looks at the legs' middle from CAMERA_DISTANCE_M; with viser's vertical field of view (75°) the
view is 2 · 0.95 m · tan(37.5°) ≈ 1.46 m high there, so the legs fill more than half of it
(tests/test_clinician_view_browser.py measures it on a screenshot). Setting the field of view
too left the 3-D view blank, so it is viser's.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from legcap import quaternion as quat
from legcap.config import SIDES, BodyModel
from legcap.types import Array

#: Bones as index pairs into [pelvis sensor origin, *JOINTS]: origin to both hips, thighs, shanks.
BONES = ((0, 1), (0, 2), (1, 3), (3, 5), (2, 4), (4, 6))
#: The parts a browser may show or hide.
TOGGLES = ("axes", "raw")
#: Colours (RGB) of the skeletons: the Live view's legend names them (legend_text).
FILTERED_RGB, RAW_RGB, REFERENCE_RGB = (30, 90, 200), (185, 185, 185), (40, 170, 60)
CAMERA_LOOK_AT = (0.05, 0.0, 0.55)
CAMERA_DIRECTION = (0.72, -0.62, 0.31)  # front right, a little above: both legs, unhidden
CAMERA_DISTANCE_M = 0.95  # viser's vertical field of view is 75°
#: The letters' strokes, in a unit box (x right, y up on the screen).
LETTER_STROKES = {
    "L": ((0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.7, 0.0)),
    "R": (
        (0.0, 0.0, 0.0, 1.0), (0.0, 1.0, 0.55, 1.0), (0.55, 1.0, 0.7, 0.85),
        (0.7, 0.85, 0.7, 0.65), (0.7, 0.65, 0.55, 0.5), (0.55, 0.5, 0.0, 0.5), (0.3, 0.5, 0.7, 0.0),
    ),
}  # fmt: skip
#: Where each side's letter stands on the floor (display frame, m): beside that leg's foot.
LETTER_PLACES = {"left": (0.1, 0.32, 0.0), "right": (0.1, -0.32, 0.0)}
LETTER_HEIGHT_M = 0.12


def _heading_turn(q_pelvis: Array) -> Array:
    """The turn about the vertical that takes the pelvis's heading to the display's +x, `(4,)`:
    navigation frame → display frame."""
    if not np.all(np.isfinite(q_pelvis)):
        return np.array([1.0, 0.0, 0.0, 0.0])
    x = quat.rotate(q_pelvis, [1.0, 0.0, 0.0])
    return quat.from_axis_angle([0.0, 0.0, 1.0], -math.atan2(x[1], x[0]))


def display_rotation(q_pelvis: Array) -> Array:
    """The pelvis orientation without its heading: frame C → display frame, `(4,)`."""
    return quat.multiply(_heading_turn(q_pelvis), q_pelvis)


def segments_in_display(q_segments: Array) -> Array:
    """Segment orientations `(5, 4)` (segment → navigation frame) as drawn: segment → display
    frame, the heading of the pelvis removed; a missing segment is drawn as the identity."""
    ok = np.isfinite(q_segments).all(axis=1, keepdims=True)
    return quat.multiply(_heading_turn(q_segments[0]), np.where(ok, q_segments, [1.0, 0, 0, 0]))


class Scene:
    """The scene nodes of one viser server and the drawing of the skeletons into them."""

    def __init__(self, server: viser.ViserServer, with_reference: bool) -> None:
        self.server = server
        sc = server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/floor", width=3.0, height=3.0, cell_size=0.1, plane="xy")
        zero = np.zeros((len(BONES), 2, 3))

        def lines(
            name: str, colour: tuple[int, int, int], px: float, visible: bool = True
        ) -> viser.LineSegmentsHandle:
            return sc.add_line_segments(
                name, zero, colors=colour, thickness=px, thickness_units="screen", visible=visible
            )

        self.h_filtered = lines("/legs/filtered", FILTERED_RGB, 6.0)
        self.h_raw = lines("/legs/raw", RAW_RGB, 2.0)
        self.h_reference = lines("/legs/reference", REFERENCE_RGB, 3.0, with_reference)
        self.h_joints = sc.add_point_cloud(
            "/legs/joints", np.zeros((7, 3), np.float32), colors=(20, 40, 120), point_size=0.022,
            point_shape="circle", precision="float32",
        )  # fmt: skip
        self.h_axes = sc.add_batched_axes(
            "/legs/axes", np.tile([1.0, 0, 0, 0], (5, 1)), np.zeros((5, 3)),
            axes_length=0.08, axes_radius=0.004, visible=False,
        )  # fmt: skip
        self._last_ok = np.zeros((3, 6, 3))  # the last finite positions, per drawn skeleton
        sc.add_arrows(
            "/facing/arrow", np.array([[[0.0, 0.0, 0.01], [0.45, 0.0, 0.01]]]), (90, 90, 90),
            shaft_radius=0.008, head_radius=0.025, head_length=0.06,
        )  # fmt: skip
        sc.add_line_segments(
            "/facing/sides", side_letters(), colors=(60, 60, 60), thickness=3.0,
            thickness_units="screen",
        )  # fmt: skip
        self.frame_camera(server.initial_camera)

    @staticmethod
    def frame_camera(camera: viser.CameraHandle | viser.InitialCameraConfig) -> None:
        """Point a browser's camera (or the server's initial one) at the legs (module docstring)."""
        direction = np.array(CAMERA_DIRECTION) / np.linalg.norm(CAMERA_DIRECTION)
        camera.look_at = CAMERA_LOOK_AT
        camera.position = tuple(np.array(CAMERA_LOOK_AT) + CAMERA_DISTANCE_M * direction)

    def show_reference(self, visible: bool) -> None:
        self.h_reference.visible = visible

    def shown(self, part: str) -> bool:
        """Whether one of TOGGLES is visible."""
        return bool(self._toggle(part).visible)

    def show(self, part: str, visible: bool) -> None:
        """Show or hide one of TOGGLES (drawn with the next frame or `Dashboard.redraw`)."""
        self._toggle(part).visible = visible

    def _toggle(self, part: str) -> viser.BatchedAxesHandle | viser.LineSegmentsHandle:
        if part not in TOGGLES:
            raise ValueError(f"scene: expected one of {TOGGLES}, got {part!r}")
        return self.h_axes if part == "axes" else self.h_raw

    @staticmethod
    def _lift(body: BodyModel) -> float:
        return max(body.thigh_length_m[s] + body.shank_length_m[s] for s in SIDES) + 0.12

    def _points(self, p: Array, which: int, lift: float) -> Array:
        """[pelvis origin, *joints] `(7, 3)` from display positions `(6, 3)`; a missing (NaN)
        joint keeps its last place rather than vanishing for a tick."""
        ok = np.isfinite(p).all(axis=1)
        self._last_ok[which][ok] = p[ok]
        return np.vstack([[0.0, 0.0, lift], self._last_ok[which]])

    def draw(
        self,
        p_filtered: Array,
        p_raw: Array,
        q_segments: Array,
        ref: Array | None,
        body: BodyModel,
    ) -> None:
        """Positions `(6, 3)` in frame C (m) (the reference's, or None), orientations `(5, 4)`;
        `body` places the pelvis so that a straight leg stands on the floor."""
        rot = display_rotation(q_segments[0])
        height = self._lift(body)
        lift = np.array([0.0, 0.0, height])
        bones = np.array(BONES)
        pts = self._points(quat.rotate(rot, p_filtered) + lift, 0, height)
        with self.server.atomic():
            self.h_filtered.points = pts[bones]
            self.h_raw.points = self._points(quat.rotate(rot, p_raw) + lift, 1, height)[bones]
            self.h_joints.points = pts.astype(np.float32)
            if ref is not None:
                p_ref = self._points(quat.rotate(rot, ref) + lift, 2, height)
                self.h_reference.points = p_ref[bones]
            if self.h_axes.visible:
                q_disp = segments_in_display(q_segments)
                # viser sends float32 in any case; said here so that the types agree
                self.h_axes.batched_wxyzs = q_disp.astype(np.float32)
                self.h_axes.batched_positions = pts[[0, 1, 2, 3, 4]].astype(np.float32)


def side_letters() -> Array:
    """The strokes of "L" beside the left leg and "R" beside the right, `(S, 2, 3)` (m, display
    frame), upright and facing the camera (its horizontal direction, CAMERA_DIRECTION)."""
    toward = np.array([CAMERA_DIRECTION[0], CAMERA_DIRECTION[1], 0.0])
    right = np.cross(-toward, [0.0, 0.0, 1.0])  # the screen's right, seen from the camera
    right /= np.linalg.norm(right)
    up = np.array([0.0, 0.0, 1.0])
    strokes = []
    for side, letter in (("left", "L"), ("right", "R")):
        base = np.array(LETTER_PLACES[side])
        for x0, y0, x1, y1 in LETTER_STROKES[letter]:
            ends = [base + LETTER_HEIGHT_M * (x * right + y * up) for x, y in ((x0, y0), (x1, y1))]
            strokes.append(ends)
    return np.array(strokes)


def legend_text(raw: bool, reference: bool) -> str:
    """The Live view's legend for the skeletons shown (markdown)."""
    parts = ["**blue, solid**: filtered (the estimate)"]
    if raw:
        parts.append("**grey, faint**: raw sensor orientations")
    if reference:
        parts.append("**green**: reference (simulation truth)")
    return (
        "Skeletons — "
        + "; ".join(parts)
        + ". Seen from the front right: the letters L and R on the floor stand beside the "
        "subject's left and right leg; the floor arrow points the way the subject faces."
    )
