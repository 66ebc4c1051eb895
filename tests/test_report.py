"""`legcap report`: one self-contained HTML file."""

import subprocess
import sys

from conftest import ROOT


def legcap(*args):
    return subprocess.run(
        [sys.executable, "-m", "legcap", *args], capture_output=True, text=True, cwd=ROOT
    )


def test_the_report_is_one_offline_html_file_with_the_sessions_results(
    simulated_session_copy, tmp_path
):
    path = simulated_session_copy  # calibrate appends to its session.yaml
    assert legcap("calibrate", str(path), "--standing", "0.5,3.5", "--quiet").returncode == 0
    out = tmp_path / "r.html"
    run = legcap("report", str(path), "--out", str(out), "--quiet")
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    for needle in (
        "Table 1",
        "Calibration",
        "forward from",
        "Knee flexion RMSE",
        "<svg",
        "Pedalling",
        "revolutions",
    ):
        assert needle in text, needle
    assert "<script" not in text and "http://" not in text.replace(
        'xmlns="http://www.w3.org/2000/svg"', ""
    )
    again = legcap("report", str(path), "--out", str(out), "--quiet")
    assert again.returncode == 2 and "already exists" in again.stderr


def test_a_report_without_a_reference_or_cycling_says_so(tmp_path):
    out = tmp_path / "qmt.html"
    run = legcap("report", str(ROOT / "recordings" / "qmt_legs"), "--out", str(out), "--quiet")
    assert run.returncode == 0, run.stderr
    text = out.read_text()
    assert "Not cycling" in text and "Table 1" not in text


def test_a_device_or_a_symlink_is_never_replaced_even_with_force(tmp_path):
    """Regression: --out /dev/stdout --force replaced the /dev/stdout symlink with a file."""
    link = tmp_path / "link.html"
    target = tmp_path / "elsewhere.html"
    target.write_text("keep")
    link.symlink_to(target)
    for out in (str(link), "/dev/null"):
        run = legcap(
            "report", str(ROOT / "recordings" / "qmt_legs"), "--out", out, "--force", "--quiet"
        )
        assert run.returncode == 2 and "not a regular file" in run.stderr
    assert link.is_symlink() and target.read_text() == "keep"
