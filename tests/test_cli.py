"""The `legcap` command line, run as a user runs it (a subprocess of `python -m legcap`)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, SIMULATED
from legcap.config import SEGMENTS


def legcap(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "legcap", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
    )


def test_simulate_writes_the_simulators_session(simulated_session, tmp_path):
    s = SIMULATED
    settings = ("--seconds", f"{s.seconds:g}", "--seed", str(s.seed), "--loss", f"{s.loss:g}")
    out = legcap("simulate", str(tmp_path / "s"), *settings, "--standing", f"{s.standing_s:g}")
    assert out.returncode == 0, out.stderr

    def strip(p):  # everything but the write time
        return [ln for ln in p.read_text().splitlines() if not ln.startswith("StartTime")]

    for name in [f"{seg}.csv" for seg in SEGMENTS] + ["reference.csv"]:
        assert strip(tmp_path / "s" / name) == strip(simulated_session / name), name


def test_demo_without_the_dashboard_prints_the_papers_table_for_the_bundled_recording():
    out = legcap("demo", "--no-dashboard")
    assert out.returncode == 0, out.stderr
    assert "Right knee" in out.stdout and "paper: before → after" in out.stdout
    assert "3.4887 → 1.9565" in out.stdout  # the paper's right knee X beside ours
    assert "Knee flexion RMSE" in out.stdout


def test_simulate_then_evaluate_gives_the_json_of_the_issue(simulated_session):
    out = legcap("evaluate", str(simulated_session), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["samples"] == 1200 and data["G"] == 1e-6 and data["R"] == 4e-4
    assert set(data["rmse_cm"]) == {"knee_left", "knee_right", "ankle_left", "ankle_right"}
    assert all(len(v["before"]) == 3 for v in data["rmse_cm"].values())
    assert (
        data["knee_flexion_rmse_deg"]["left"]["after"]
        < data["knee_flexion_rmse_deg"]["left"]["before"]
    )


def test_command_line_noise_wins_over_the_session_which_wins_over_the_config(
    simulated_session, tmp_path
):
    cfg = yaml.safe_load((ROOT / "static_configs" / "default.yaml").read_text())
    cfg["filter"]["R"] = 1.0e-2
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    by_session = json.loads(
        legcap("evaluate", str(simulated_session), "--json", "--config", str(cfg_path)).stdout
    )
    assert by_session["R"] == 4e-4  # session.yaml says 4e-4
    by_option = json.loads(
        legcap(
            "evaluate",
            str(simulated_session),
            "--json",
            "--R",
            "1e-3",
            "--G",
            "1e-6,1e-6,2e-6,2e-6",
        ).stdout
    )
    assert by_option["R"] == 1e-3 and by_option["G"] == [1e-6, 1e-6, 2e-6, 2e-6]
    assert by_option["rmse_cm"] != by_session["rmse_cm"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("simulate", "{tmp}/new", "--seconds", "-3"), "--seconds: expected a number from 1"),
        (("simulate", "{tmp}/new", "--loss", "1.5"), "--loss: expected a number from 0 to 0.9"),
        (("simulate", "{tmp}/new", "--seconds", "abc"), "got 'abc'"),
        (("evaluate", "{tmp}/absent"), "absent: not a session folder (no such directory)"),
        (("evaluate", "{session}/session.yaml"), "not a session folder (a file, not a folder)"),
        (("evaluate", "{session}", "--G", "fast"), "--G: expected a positive number"),
        (("evaluate", "{session}", "--config", "{tmp}/none.yaml"), "none.yaml: file not found"),
        (("frobnicate",), "invalid choice: 'frobnicate'"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    simulated_session, tmp_path, args, message
):
    args = [a.format(tmp=tmp_path, session=simulated_session) for a in args]
    out = legcap(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("legcap: error:") and message in lines[0], (
        out.stderr
    )
    assert "Traceback" not in out.stderr and out.stdout == ""
    assert not (tmp_path / "new").exists()


def test_simulate_refuses_an_existing_folder_and_keeps_it(simulated_session):
    before = (simulated_session / "pelvis.csv").read_bytes()
    out = legcap("simulate", str(simulated_session))
    assert out.returncode == 2 and "already exists" in out.stderr
    assert (simulated_session / "pelvis.csv").read_bytes() == before


def test_a_session_without_reference_cannot_be_scored(simulated_session_copy):
    copy = simulated_session_copy
    text = (copy / "session.yaml").read_text().replace("reference: reference.csv\n", "")
    (copy / "session.yaml").write_text(text)
    out = legcap("evaluate", str(copy))
    assert out.returncode == 2 and "has no reference" in out.stderr


def test_python_dash_m_app_shows_help():
    out = legcap("--help")
    assert out.returncode == 0 and "simulate" in out.stdout and "evaluate" in out.stdout


def test_a_bad_line_in_a_sensor_file_is_skipped_and_reported(simulated_session_copy):
    copy = simulated_session_copy
    lines = (copy / "thigh_left.csv").read_text().splitlines(keepends=True)
    lines[40] = "41,12345,not-a-number,0,0,0,0,0,0\n"
    (copy / "thigh_left.csv").write_text("".join(lines))
    out = legcap("evaluate", str(copy), "--json")
    assert out.returncode == 0, out.stderr
    assert (
        "thigh_left.csv: skipped 1 bad line(s), first: line 41: a field is not a number"
        in out.stderr
    )
    assert json.loads(out.stdout)["frames_scored"]["knee_left"] > 0


def test_a_sensor_file_that_is_not_a_dot_export_is_one_clear_error(simulated_session_copy):
    copy = simulated_session_copy
    (copy / "pelvis.csv").write_text("hello,world\n1,2\n")
    out = legcap("evaluate", str(copy))
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1
    assert "pelvis.csv: not a DOT export" in out.stderr


def test_demo_serves_the_dashboard_on_loopback_and_prints_both_links():
    out = legcap("demo", "--port", "0", "--duration", "2", "--quiet")
    assert out.returncode == 0, out.stderr
    operator, viewer = (ln for ln in out.stdout.splitlines() if ln.startswith("legcap dashboard"))
    assert operator.startswith("legcap dashboard: http://127.0.0.1:") and "?token=" in operator
    assert "view only" in viewer and "?token=" in viewer
    assert operator.split("?token=")[1] != viewer.split("?token=")[1]
    assert "unencrypted" not in out.stderr  # loopback: nothing travels on the network


def test_a_dashboard_on_every_interface_prints_reachable_links_and_warns_of_plain_http(
    simulated_session,
):
    out = legcap(
        "replay",
        str(simulated_session),
        "--host",
        "0.0.0.0",
        "--port",
        "0",
        "--duration",
        "1",
        "--quiet",
    )
    assert out.returncode == 0, out.stderr
    operator = next(ln for ln in out.stdout.splitlines() if ln.startswith("legcap dashboard: "))
    assert "?token=" in operator and "0.0.0.0" not in out.stdout
    assert "patient data" in out.stderr and "unencrypted" in out.stderr


def test_a_busy_port_or_a_short_token_is_one_clear_line(simulated_session):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = legcap("replay", str(simulated_session), "--port", str(port), "--duration", "1")
    assert out.returncode == 2 and "already in use" in out.stderr and "Traceback" not in out.stderr
    out = legcap(
        "replay", str(simulated_session), "--token", "short", "--port", "0", "--duration", "1"
    )
    assert out.returncode == 2 and "--token" in out.stderr


def test_pedalling_prints_cadence_and_rom_and_refuses_a_non_cycling_recording():
    out = legcap("pedalling", str(ROOT / "recordings" / "sim_pedalling_60s"), "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["cycling"] and abs(result["summary"]["cadence_rpm"] - 60) < 2
    assert len(result["revolutions"]) == result["summary"]["revolutions"]
    out = legcap("pedalling", str(ROOT / "recordings" / "qmt_legs"), "--quiet")
    assert out.returncode == 0 and "not cycling" in out.stdout


def test_tune_prints_the_maximum_likelihood_noise_and_flags_a_value_at_the_range_edge():
    out = legcap("tune", str(ROOT / "recordings" / "sim_pedalling_60s"), "--json")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["log_likelihood"] > result["start_log_likelihood"]
    out = legcap("tune", str(ROOT / "recordings" / "qmt_legs"), "--quiet")
    assert out.returncode == 0 and "edge of the search range" in out.stdout


@pytest.mark.parametrize(
    "command", [("scan", "--timeout", "1"), ("live", "--duration", "1", "--no-dashboard")]
)
def test_without_bluetooth_scan_and_live_say_so_in_one_line(tmp_path, command):
    """Regression: `legcap live` on a machine without BlueZ was an internal FileNotFoundError."""
    import os

    env = dict(os.environ, DBUS_SYSTEM_BUS_ADDRESS=f"unix:path={tmp_path}/no-such-bus")
    out = subprocess.run(
        [sys.executable, "-m", "legcap", *command],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert "Bluetooth is not available" in out.stderr and "--emulate" in out.stderr
    assert "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_a_bundled_recording_is_found_by_its_name_from_any_folder(tmp_path, monkeypatch):
    """Issue 15 trial: after `pip install`, `legcap replay recordings/sim_guided_40s` (the
    README's spelling) and `legcap replay qmt_legs` found no such folder."""
    from legcap.bundled import recording
    from legcap.cli import main
    from legcap.cli.common import session_folder

    monkeypatch.chdir(tmp_path)
    assert session_folder("qmt_legs") == recording("qmt_legs")
    assert session_folder("recordings/sim_guided_40s") == recording("sim_guided_40s")
    assert session_folder("elsewhere/qmt_legs") == Path("elsewhere/qmt_legs")  # a path stays one
    (tmp_path / "qmt_legs").mkdir()  # a folder of that name here is the user's: it wins
    assert session_folder("qmt_legs") == Path("qmt_legs")
    monkeypatch.chdir(tmp_path.parent)
    assert main(["replay", "sim_guided_40s", "--no-dashboard", "--duration", "0.2", "--quiet"]) == 0
