"""Forward kinematics (eqs. 9–14) and joint angles on hand-checked poses."""

import numpy as np
import pytest

from legcap import quaternion as quat
from legcap.config import JOINTS, SEGMENTS, BodyModel
from legcap.kinematics import (
    THIGH_STANDING_IN_PELVIS,
    hip_angles,
    joint_angles,
    joint_positions,
    knee_flexion,
    segment_orientations,
    shank_from_knee_angle,
    thigh_from_hip_angles,
)

BODY = BodyModel(
    thigh_length_m={"left": 0.40, "right": 0.45},
    shank_length_m={"left": 0.38, "right": 0.43},
    hip_position_m={"left": (-0.05, 0.10, -0.12), "right": (-0.05, -0.10, -0.12)},
)
X, Y, Z = np.eye(3)


def pose(q_pelvis, hip_deg=(0.0, 0.0), knee_deg=(0.0, 0.0)):
    """Segment orientations (5, 4) for hip and knee flexion per leg (left, right)."""
    q = np.empty((5, 4))
    q[0] = q_pelvis
    for i, side in enumerate(("left", "right")):
        qt = thigh_from_hip_angles(q_pelvis, np.radians(hip_deg[i]), 0.0, 0.0, side)
        q[SEGMENTS.index(f"thigh_{side}")] = qt
        q[SEGMENTS.index(f"shank_{side}")] = shank_from_knee_angle(qt, np.radians(knee_deg[i]))
    return q


def at(positions, joint):
    return positions[JOINTS.index(joint)]


def test_the_papers_direction_cosine_matrix_is_the_transpose_of_ours():
    q0, q1, q2, q3 = quat.normalize(np.array([0.8, 0.2, -0.3, 0.47]))
    C_nb = np.array([  # eq. 9, written out from the paper
        [2 * q0**2 + 2 * q1**2 - 1, 2 * q1 * q2 + 2 * q0 * q3, 2 * q1 * q3 - 2 * q0 * q2],
        [2 * q1 * q2 - 2 * q0 * q3, 2 * q0**2 + 2 * q2**2 - 1, 2 * q2 * q3 + 2 * q0 * q1],
        [2 * q1 * q3 + 2 * q0 * q2, 2 * q2 * q3 - 2 * q0 * q1, 2 * q0**2 + 2 * q3**2 - 1],
    ])  # fmt: skip
    np.testing.assert_allclose(quat.as_matrix([q0, q1, q2, q3]).T, C_nb, atol=1e-15)


def test_standing_straight_legs_hang_below_the_hips():
    p = joint_positions(pose(quat.IDENTITY), BODY)
    for side, lp, ld in (("left", 0.40, 0.38), ("right", 0.45, 0.43)):
        hip = np.array(BODY.hip_position_m[side])
        np.testing.assert_allclose(at(p, f"hip_{side}"), hip, atol=1e-15)
        np.testing.assert_allclose(at(p, f"knee_{side}"), hip - lp * Z, atol=1e-15)
        np.testing.assert_allclose(at(p, f"ankle_{side}"), hip - (lp + ld) * Z, atol=1e-15)


def test_a_90_degree_knee_puts_the_ankle_behind_the_knee():
    q = pose(quat.IDENTITY, knee_deg=(90.0, 90.0))
    p = joint_positions(q, BODY)
    np.testing.assert_allclose(at(p, "ankle_right") - at(p, "knee_right"), -0.43 * X, atol=1e-15)
    assert np.degrees(knee_flexion(q[1], q[3])) == pytest.approx(90.0)


def test_a_90_degree_hip_flexion_puts_the_knee_in_front_of_the_hip():
    q = pose(quat.IDENTITY, hip_deg=(90.0, 30.0))
    p = joint_positions(q, BODY)
    np.testing.assert_allclose(at(p, "knee_left") - at(p, "hip_left"), 0.40 * X, atol=1e-15)
    d = at(p, "knee_right") - at(p, "hip_right")
    np.testing.assert_allclose(
        d, 0.45 * (np.sin(np.radians(30)) * X - np.cos(np.radians(30)) * Z), atol=1e-15
    )
    angles = joint_angles(q)
    assert np.degrees(angles["hip_flexion_left"]) == pytest.approx(90.0)
    assert np.degrees(angles["hip_flexion_right"]) == pytest.approx(30.0)


def test_rotating_the_whole_body_leaves_positions_in_the_pelvis_frame_unchanged():
    upright = pose(quat.IDENTITY, hip_deg=(40, 60), knee_deg=(70, 100))
    turn = quat.from_axis_angle(quat.normalize(np.array([0.3, -0.5, 0.8])), np.radians(50))
    rotated = quat.multiply(turn, upright)  # the same pose, pelvis tilted and turned in the world
    np.testing.assert_allclose(
        joint_positions(rotated, BODY), joint_positions(upright, BODY), atol=1e-14
    )
    for key, value in joint_angles(rotated).items():
        assert value == pytest.approx(joint_angles(upright)[key])


def test_a_non_identity_mounting_is_undone_before_the_kinematics():
    segments = pose(quat.IDENTITY, hip_deg=(30, 50), knee_deg=(60, 90))
    # Left thigh and shank sensors strapped upside down (x up), as in the Allwillcome session.
    mounting = np.tile(quat.IDENTITY, (5, 1))
    flip = quat.from_axis_angle(Y, np.pi)
    for seg in ("thigh_left", "shank_left"):
        mounting[SEGMENTS.index(seg)] = flip
    sensors = quat.multiply(segments, quat.conjugate(mounting))
    recovered = segment_orientations(sensors, mounting)
    np.testing.assert_allclose(
        joint_positions(recovered, BODY), joint_positions(segments, BODY), atol=1e-14
    )
    unmounted = joint_positions(sensors, BODY)
    assert at(unmounted, "knee_left")[2] > at(unmounted, "hip_left")[2]  # knee above the hip


def test_a_missing_sensor_makes_its_joints_missing_only():
    q = pose(quat.IDENTITY)
    q[SEGMENTS.index("shank_left")] = np.nan
    p = joint_positions(q, BODY)
    assert np.isnan(at(p, "ankle_left")).all()
    assert np.isfinite(at(p, "knee_left")).all() and np.isfinite(at(p, "ankle_right")).all()


def test_hip_abduction_is_positive_away_from_the_midline_on_both_legs():
    for side, lateral in (("left", Y), ("right", -Y)):
        qt = thigh_from_hip_angles(quat.IDENTITY, 0.0, np.radians(20), 0.0, side)
        flexion, abduction = hip_angles(quat.IDENTITY, qt, side)
        assert np.degrees(abduction) == pytest.approx(20) and abs(flexion) < 1e-12
        knee_dir = quat.rotate(qt, X)
        assert knee_dir @ lateral > 0  # the knee moved outward


def test_the_standing_thigh_points_down_with_its_y_axis_to_the_left():
    R = quat.as_matrix(THIGH_STANDING_IN_PELVIS)
    np.testing.assert_allclose(R[:, 0], -Z, atol=1e-15)
    np.testing.assert_allclose(R[:, 1], Y, atol=1e-15)
    np.testing.assert_allclose(R[:, 2], X, atol=1e-15)  # z anterior when standing


def test_the_compiled_live_frame_agrees_with_the_vectorised_kinematics():
    from legcap.kinematics import FRAME_ANGLES, frame_kinematics

    rng = np.random.default_rng(5)
    q = quat.normalize(rng.normal(size=(3, 5, 4)))
    q[1, 3] = np.nan  # a missing left shank
    q[2, 0] = np.nan  # a missing pelvis
    mounting = quat.normalize(rng.normal(size=(5, 4)))
    heading = quat.from_axis_angle(Z, rng.uniform(-np.pi, np.pi, 5))
    q_seg, positions, angles = frame_kinematics(q, mounting, BODY, heading)
    reference = segment_orientations(q, mounting, heading)
    np.testing.assert_allclose(q_seg, reference, atol=1e-15)
    np.testing.assert_allclose(positions, joint_positions(reference, BODY), atol=1e-14)
    expected = joint_angles(reference)
    np.testing.assert_allclose(
        angles, np.stack([expected[k] for k in FRAME_ANGLES], axis=-1), atol=1e-12
    )
    assert np.isnan(positions[2]).all() and np.isnan(positions[1, JOINTS.index("ankle_left")]).all()
