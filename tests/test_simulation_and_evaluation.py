"""The simulator and the Table-1 evaluation: determinism, truth, and the paper's effect."""

import json
from pathlib import Path

import numpy as np
import pytest

from legcap.config import SEGMENTS, load_config
from legcap.evaluation import PAPER_TABLE1, evaluate
from legcap.formats.session import read_session
from legcap.kinematics import joint_angles
from legcap.sources.simulator import SimulationSettings, simulate, write_simulation

JOINTS4 = ("knee_left", "knee_right", "ankle_left", "ankle_right")


@pytest.fixture(scope="module")
def sixty_seconds(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "pedalling"
    write_simulation(path, simulate(SimulationSettings(seconds=60, seed=3)))
    return path


def test_the_same_seed_writes_the_same_session(tmp_path):
    s = SimulationSettings(seconds=5, seed=7, loss=0.1)
    a, b = (
        write_simulation(tmp_path / "a", simulate(s)),
        write_simulation(tmp_path / "b", simulate(s)),
    )

    def strip(p):  # everything but the write time
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("StartTime")]

    for name in [f"{seg}.csv" for seg in SEGMENTS] + ["reference.csv"]:
        assert strip(a / name) == strip(b / name)
    other = write_simulation(
        tmp_path / "c", simulate(SimulationSettings(seconds=5, seed=8, loss=0.1))
    )
    assert (other / "pelvis.csv").read_text() != (a / "pelvis.csv").read_text()


def test_the_simulated_motion_is_pedalling_within_the_stated_ranges():
    sim = simulate(SimulationSettings(seconds=20, seed=1))
    angles = {k: np.degrees(v) for k, v in joint_angles(sim.q_true).items()}
    for side in ("left", "right"):
        assert (
            29 < angles[f"knee_flexion_{side}"].min() < 32
            and 108 < angles[f"knee_flexion_{side}"].max() < 111
        )
        assert (
            18 < angles[f"hip_flexion_{side}"].min() < 23
            and 57 < angles[f"hip_flexion_{side}"].max() < 62
        )
    # legs in anti-phase: the knee angles are strongly anti-correlated
    assert np.corrcoef(angles["knee_flexion_left"], angles["knee_flexion_right"])[0, 1] < -0.9
    np.testing.assert_allclose(
        np.degrees(sim.knee_flexion),
        np.stack([angles["knee_flexion_left"], angles["knee_flexion_right"]], 1),
        atol=1e-9,
    )
    assert 55 < sim.cadence_rpm.mean() < 65


def test_packet_loss_removes_samples_from_the_files():
    sim = simulate(SimulationSettings(seconds=30, seed=4, loss=0.1))
    lost = 1 - sim.received.mean()
    assert 0.08 < lost < 0.12


def test_filtering_lowers_every_joint_and_axis_error_like_the_papers_table_1(sixty_seconds):
    result = evaluate(read_session(sixty_seconds))
    ours, paper = [], []
    for joint in JOINTS4:
        before = np.array(result.rmse_cm[joint]["before"])
        after = np.array(result.rmse_cm[joint]["after"])
        assert np.all(after < 0.8 * before), (joint, before, after)
        assert result.p90_cm[joint]["after"] < 0.8 * result.p90_cm[joint]["before"]
        ours.append(after / before)
        paper.append(
            np.array(PAPER_TABLE1[joint]["after"]) / np.array(PAPER_TABLE1[joint]["before"])
        )
    # the mean relative reduction is of the paper's size (paper: 52 % of the error remains)
    assert 0.25 < np.mean(ours) < 0.7 and abs(np.mean(ours) - np.mean(paper)) < 0.2
    for side in ("left", "right"):
        k = result.knee_flexion_rmse_deg[side]
        assert k["after"] < k["before"] < 5.0
    assert result.samples == 3600 and set(result.frames_scored.values()) == {3600}


def test_evaluation_scores_only_frames_whose_sensors_all_reported(tmp_path):
    path = write_simulation(
        tmp_path / "lossy", simulate(SimulationSettings(seconds=20, seed=5, loss=0.1))
    )
    session = read_session(path)
    result = evaluate(session)
    pelvis = session.read_sensor("pelvis").rows
    assert result.frames_scored["knee_left"] < pelvis
    assert result.frames_scored["ankle_left"] < result.frames_scored["knee_left"]
    expected = 1200 * 0.9**2
    assert abs(result.frames_scored["knee_right"] - expected) < 0.1 * expected
    data = result.to_json()
    assert json.loads(json.dumps(data)) == data
    assert set(data) == {
        "samples",
        "G",
        "R",
        "frames_scored",
        "rmse_cm",
        "p90_cm",
        "knee_flexion_rmse_deg",
    }
    assert set(data["rmse_cm"]) == set(JOINTS4) and len(data["rmse_cm"]["knee_left"]["after"]) == 3


def test_the_evaluation_uses_the_session_body_model(sixty_seconds, tmp_path):
    session = read_session(sixty_seconds)
    from dataclasses import replace

    body = replace(session.config.body, thigh_length_m={"left": 0.40, "right": 0.45})
    wrong = evaluate(session, replace(session.config, body=body))
    right = evaluate(session)
    assert wrong.rmse_cm["knee_left"]["after"][2] > 3 * right.rmse_cm["knee_left"]["after"][2]
    assert wrong.rmse_cm["knee_right"] == right.rmse_cm["knee_right"]
    assert load_config().body == session.config.body
