"""`legcap report`: one self-contained HTML file."""

import math
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
import yaml

from conftest import ROOT
from legcap.report import iso_time, mounting_words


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


# -- the report read by a clinician: the bundled pedalling session --------------------------------

BUNDLED = ROOT / "recordings" / "sim_pedalling_60s"
#: Code names a clinician should not meet: segment and joint keys, angle keys.
CODE_NAME = re.compile(
    r"\b(?:pelvis|thigh|shank|knee|hip|ankle)_(?:left|right)\b|_(?:flexion|abduction)\b"
)
SVG = "{http://www.w3.org/2000/svg}"


@pytest.fixture(scope="module")
def bundled_report(tmp_path_factory):
    """The bundled session's report, split at its appendix: (page, before, appendix)."""
    out = tmp_path_factory.mktemp("report") / "bundled.html"
    run = legcap("report", str(BUNDLED), "--out", str(out), "--quiet")
    assert run.returncode == 0, run.stderr
    page = out.read_text()
    body, appendix = page.split("<h2>Appendix", 1)
    return page, body, appendix


@pytest.mark.slow
def test_the_report_says_the_cadence_once_and_it_is_the_simulated_one(bundled_report):
    page, _, _ = bundled_report
    simulated = yaml.safe_load((BUNDLED / "session.yaml").read_text())["recording"]["simulation"]
    figures = re.findall(r"(\d+(?:\.\d+)?) ?rpm", page)
    assert len(figures) == 1, figures
    assert abs(float(figures[0]) - simulated["cadence_rpm"]) <= 1.0


@pytest.mark.slow
def test_the_report_shows_the_average_pedal_cycle_with_a_band_not_every_revolution(bundled_report):
    _, body, _ = bundled_report
    charts = [ET.fromstring(svg) for svg in re.findall(r"<svg.*?</svg>", body, re.S)]
    cycle = [
        c
        for c in charts
        if any("average pedal cycle" in (t.text or "") for t in c.iter(f"{SVG}text"))
    ]
    assert len(cycle) == 2  # knee, hip
    for chart in cycle:
        texts = " ".join(t.text or "" for t in chart.iter(f"{SVG}text"))
        assert "left" in texts and "right" in texts and "(°)" in texts and "(%" in texts
        bands = [p for p in chart.iter(f"{SVG}polyline") if p.get("class") == "band"]
        assert len(bands) == 2  # one per leg
    assert not any(
        "over time" in (t.text or "") for c in charts for t in c.iter(f"{SVG}text")
    )  # the angles over the whole session are for sessions that do not pedal
    assert "peak hip flexion" in body and "standard deviation" in body


@pytest.mark.slow
def test_the_report_uses_iso_dates_and_anatomical_names_and_keeps_quaternions_for_the_appendix(
    bundled_report,
):
    page, body, appendix = bundled_report
    # session.yaml says 2026-12-12_06:05:45_139 UTC
    assert "2026-12-12 06:05 UTC" in body and "_06:05:45" not in page
    text = re.sub(r"<[^>]+>", " ", body)
    assert not CODE_NAME.search(text), CODE_NAME.search(text)
    for words in ("left knee flexion", "right hip flexion", "right knee", "left thigh strap"):
        assert words in text, words
    assert "aligned with the segment (0°)" in text
    assert "w, x, y, z" not in body and "w, x, y, z" in appendix
    assert "+1.0000, +0.0000, +0.0000, +0.0000" in appendix


def test_a_strap_mounting_reads_as_an_angle_about_a_named_axis():
    half = math.radians(21) / 2
    about_long_axis = (math.cos(half), math.sin(half), 0.0, 0.0)  # x runs down the thigh
    assert mounting_words("thigh_left", about_long_axis) == (
        "left thigh strap 21° from the segment, about its long axis"
    )
    tilted = (math.cos(half), math.sin(half) * 0.6, 0.0, math.sin(half) * 0.8)
    assert mounting_words("shank_right", tilted) == "right shank strap 21° from the segment"
    assert (
        mounting_words("pelvis", (-1.0, 0.0, 0.0, 0.0))
        == "pelvis strap aligned with the segment (0°)"
    )


@pytest.mark.parametrize(
    ("given", "shown"),
    [
        ("2026-12-17_13:05:00_139 UTC", "2026-12-17 13:05 UTC"),  # legcap's own
        ("2026-12-17T13:05:00Z", "2026-12-17 13:05 UTC"),
        ("2026-12-17T14:05:00+01:00", "2026-12-17 13:05 UTC"),
        ("yesterday <b>", "yesterday <b>"),  # as it is; the page escapes it
    ],
)
def test_recording_times_are_shown_as_iso_dates_in_utc(given, shown):
    assert iso_time(given) == shown
