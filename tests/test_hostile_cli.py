"""The command line as a careless user or a hostile file name meets it: every mistake is one line
`legcap: error: …` with exit 2 and no traceback, nothing a session needs is ever written over,
and whatever a session or a name holds is shown as text (report HTML, terminal)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml

from conftest import ROOT
from legcap.ble.acquisition import SensorHealth
from legcap.cli import CLOSED_PIPE, main
from legcap.cli.parser import build_parser
from legcap.config import SEGMENTS
from legcap.status import health_table
from legcap.writing import write_text


def one_error_line(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run `legcap argv --quiet` in process; assert exit 2 and one error line on stderr (the
    progress lines left out: they are not errors); return it."""
    status = main([*argv, "--quiet"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert status == 2, err
    assert len(lines) == 1 and lines[0].startswith("legcap: error: "), err
    assert "Traceback" not in err and "internal error" not in err
    return lines[0]


# -- numeric options: finite and in range, checked while parsing ------------------------------


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["simulate", "{tmp}/new", "--seconds", "0.01"], "--seconds: expected a number from 1"),
        (["simulate", "{tmp}/new", "--seconds", "nan"], "--seconds"),
        (["simulate", "{tmp}/new", "--seconds", "inf"], "--seconds"),
        (["simulate", "{tmp}/new", "--loss", "0.95"], "--loss: expected a number from 0 to 0.9"),
        (["simulate", "{tmp}/new", "--seed", "-1"], "--seed: expected a whole number"),
        (["simulate", "{tmp}/new", "--seed", "9" * 5000], "--seed: expected a whole number"),
        (["simulate", "{tmp}/new", "--standing", "nan"], "--standing"),
        (["simulate", "{tmp}/new", "--seconds", "5", "--standing", "5"], "--standing: expected"),
        (["simulate", "{tmp}/new", "--mounting-error", "nan"], "--mounting-error"),
        (["simulate", "{tmp}/new", "--heading-offset", "inf"], "--heading-offset"),
        (["simulate", "{tmp}/new", "--heading-offset", "-5"], "--heading-offset"),
        (["demo", "--speed", "nan"], "--speed: expected a number from 0.25 to 8"),
        (["replay", "{session}", "--speed", "inf"], "--speed"),
        (["demo", "--duration", "inf"], "--duration"),
        (["live", "--emulate", "--duration", "-1"], "--duration"),
        (["scan", "--timeout", "-1"], "--timeout: expected a number > 0"),
        (["scan", "--timeout", "nan"], "--timeout"),
    ],
)
def test_a_number_that_is_not_finite_or_out_of_range_is_one_line(
    capsys, simulated_session, tmp_path, argv, says
):
    argv = [a.format(tmp=tmp_path, session=simulated_session) for a in argv]
    assert says in one_error_line(capsys, argv)
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize(
    ("window", "says"),
    [
        ("1,inf", "expected finite seconds"),
        ("nan,3", "expected finite seconds"),
        ("5,1", "expected 0 ≤ START < END"),
        ("a,b", "expected START,END in seconds"),
        ("", "expected START,END in seconds"),
        ("100,200", "is not inside the session"),
        ("19.5,40", "is not inside the session"),
        ("3,3.5", "at least 1 s"),
    ],
)
def test_a_calibration_window_that_is_not_in_the_recording_is_one_line(
    capsys, simulated_session, window, says
):
    line = one_error_line(capsys, ["calibrate", str(simulated_session), "--standing", window])
    assert line.startswith("legcap: error: --standing: ") and says in line


# -- output paths that cannot be written ---------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["simulate", "/proc/legcap-x", "--seconds", "1"], "/proc/legcap-x: cannot write ("),
        (["simulate", "{file}/x", "--seconds", "1"], "{file}: not a folder"),
        (["simulate", "{file}/deeper/x"], "{file}: not a folder"),
        (["simulate", "  "], "OUT_DIR: expected a folder name"),
        (["report", "{session}", "--out", ""], "--out: expected a file name"),
        (["export", "{session}", "--to", "csv", "--out", " "], "--out: expected a file name"),
        (["import", "{file}-new", *[str(ROOT)] * 5, "--yes"], f"{ROOT}: not a file"),
        (["import", "{file}/x", "--qmt", "{file}"], "{file}: not a folder"),
        (["report", "{session}", "--out", "{file}/x.html"], "{file}: not a folder"),
        (["export", "{session}", "--to", "csv", "--out", "{file}/x.csv"], "{file}: not a folder"),
        (["report", "{session}", "--out", "/proc/legcap-x.html"], "/proc/legcap-x.html: cannot"),
        (["export", "{session}", "--to", "sto", "--out", "/sys/legcap.sto"], "/sys/legcap.sto"),
        # issue 15 trial: "internal error: OSError: [Errno 36] File name too long"
        (["export", "{session}", "--to", "csv", "--out", "x" * 300 + ".csv"], "File name too long"),
        (["report", "{session}", "--out", "y" * 300 + ".html"], "File name too long"),
        (["simulate", "z" * 300, "--seconds", "1"], "File name too long"),
    ],
)
def test_an_output_path_that_cannot_be_written_is_one_line_naming_it(
    capsys, simulated_session, tmp_path, argv, says
):
    file = tmp_path / "a-file"
    file.write_text("keep")
    argv = [a.format(file=file, session=simulated_session) for a in argv]
    assert says.format(file=file) in one_error_line(capsys, argv)
    assert file.read_text() == "keep"


def _with_file_size_limit(argv: list[str], limit_bytes: int) -> subprocess.CompletedProcess[str]:
    """`legcap argv` in a process whose files cannot grow past `limit_bytes` (RLIMIT_FSIZE; the
    write then fails with EFBIG, as on a full disk): a real failed write, even as root."""
    code = (
        "import resource, signal, sys\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))\n"
        "from legcap.cli import main\n"
        "raise SystemExit(main(sys.argv[1:]))\n"
    )
    return subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=ROOT, timeout=300
    )


@pytest.mark.parametrize("command", ["calibrate", "export", "simulate"])
def test_a_failed_write_is_one_line_and_leaves_no_half_written_file(
    simulated_session_copy, tmp_path, command
):
    session = simulated_session_copy
    yaml_before = (session / "session.yaml").read_bytes()
    names_before = sorted(p.name for p in session.iterdir())
    out = tmp_path / "out"
    argv = {
        "calibrate": ["calibrate", str(session), "--standing", "0.5,3.5"],
        "export": ["export", str(session), "--to", "csv", "--out", str(out / "j.csv")],
        "simulate": ["simulate", str(out / "sim"), "--seconds", "30"],
    }[command]
    run = _with_file_size_limit([*argv, "--quiet"], 2000)
    lines = run.stderr.strip().splitlines()
    assert run.returncode == 2, run.stderr
    assert len(lines) == 1 and "cannot write (File too large)" in lines[0], run.stderr
    assert (session / "session.yaml").read_bytes() == yaml_before
    assert sorted(p.name for p in session.iterdir()) == names_before  # no temporary file left
    assert not (out / "j.csv").exists() and not (out / "sim").exists()
    assert [p for p in out.rglob("*") if p.is_file()] == []


def test_a_failed_write_keeps_the_old_target_and_leaves_no_temporary_file(tmp_path):
    target = tmp_path / "report.html"
    target.write_text("the old report")
    with pytest.raises(UnicodeEncodeError):  # fails in the middle of writing
        write_text(target, "half\udcff", force=True)
    assert target.read_text() == "the old report"
    assert [p.name for p in tmp_path.iterdir()] == ["report.html"]


# -- nothing a session needs is written over, --force included ---------------------------------


def _own_file_spellings(session: Path, tmp_path: Path) -> list[str]:
    link_to_folder = tmp_path / "link-to-session"
    link_to_folder.symlink_to(session)
    hard = tmp_path / "hard-link.csv"
    os.link(session / "pelvis.csv", hard)
    symlink = tmp_path / "symlink.csv"
    symlink.symlink_to(session / "thigh_left.csv")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    return [
        *(str(session / f"{seg}.csv") for seg in SEGMENTS),
        str(session / "session.yaml"),
        str(session / "reference.csv"),
        str(session),
        f"{session}/./pelvis.csv",
        f"{session}/../{session.name}/session.yaml",
        str(link_to_folder / "reference.csv"),
        str(hard),
        str(symlink),
        str(fifo),
        "/dev/null",
    ]


@pytest.mark.parametrize("command", ["report", "export-csv", "export-sto"])
def test_report_and_export_never_write_over_a_file_of_their_session(
    capsys, simulated_session_copy, tmp_path, command
):
    session = simulated_session_copy
    before = {p: p.read_bytes() for p in session.iterdir() if p.is_file()}
    head = {
        "report": ["report", str(session)],
        "export-csv": ["export", str(session), "--to", "csv"],
        "export-sto": ["export", str(session), "--to", "sto"],
    }[command]
    for out in _own_file_spellings(session, tmp_path):
        line = one_error_line(capsys, [*head, "--out", out, "--force", "--quiet"])
        assert "never replaced" in line or "not a regular file" in line, (out, line)
    assert {p: p.read_bytes() for p in session.iterdir() if p.is_file()} == before
    assert os.path.samefile(tmp_path / "hard-link.csv", session / "pelvis.csv")
    assert (tmp_path / "symlink.csv").is_symlink()


# -- options that would do nothing are refused ---------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["demo", "--no-dashboard", "--record", "{tmp}/rec"], "--record: does not apply"),
        (["demo", "--no-dashboard", "--speed", "2"], "--speed: does not apply"),
        (["demo", "--no-dashboard", "--duration", "3"], "--duration: does not apply"),
        (["demo", "--config", "{tmp}/c.yaml"], "--config: does not apply"),
        (["demo", "--no-dashboard", "--data-dir", "{tmp}/d"], "--data-dir: does not apply"),
        (["demo", "--no-dashboard", "--open"], "--open: does not apply"),
        (["replay", "{session}", "--no-dashboard", "--port", "9000"], "--port: does not apply"),
        (["replay", "{session}", "--no-dashboard", "--token", "x" * 20], "--token: does not"),
        (["live", "--no-dashboard", "--host", "0.0.0.0"], "--host: does not apply"),
        (["import", "{tmp}/new", "--qmt", "q.mat", "--map", "a=pelvis"], "--map: does not apply"),
        (["import", "{tmp}/new", "--qmt", "q.mat", "--mounting", "pelvis=1,0,0,0"], "--mounting"),
        (["import", "{tmp}/new", "--qmt", "q.mat", "--yes"], "--yes: does not apply"),
        (["import", "{tmp}/new", "--qmt", "q.mat", "--config", "c.yaml"], "--config"),
        (["inspect", "{session}/pelvis.csv", "--config", "c.yaml"], "--config: does not apply"),
    ],
)
def test_an_option_that_would_be_ignored_is_refused(
    capsys, simulated_session, tmp_path, argv, says
):
    argv = [a.format(tmp=tmp_path, session=simulated_session) for a in argv]
    assert says in one_error_line(capsys, argv)
    assert not (tmp_path / "rec").exists() and not (tmp_path / "new").exists()


@pytest.mark.parametrize(
    ("pair", "says"),
    [
        ("elsewhere.csv=pelvis", "elsewhere.csv' is not one of the files given"),
        ("pelvis.csv=torso", "expected a segment, one of pelvis"),
        ("pelvis.csv=", "expected NAME=VALUE"),
    ],
)
def test_a_map_that_names_no_given_file_or_no_segment_is_refused(
    capsys, simulated_session, tmp_path, pair, says
):
    files = [str(simulated_session / f"{seg}.csv") for seg in SEGMENTS]
    line = one_error_line(capsys, ["import", str(tmp_path / "new"), *files, "--map", pair, "--yes"])
    assert says in line
    assert not (tmp_path / "new").exists()


# -- the process: --debug anywhere, a closed pipe -----------------------------------------------


@pytest.mark.parametrize(
    ("argv", "debug"),
    [
        (["--debug", "inspect", "x"], True),
        (["inspect", "--debug", "x"], True),
        (["inspect", "x", "--debug"], True),
        (["evaluate", "S", "--G", "1e-6", "--debug"], True),
        (["inspect", "x"], False),
    ],
)
def test_debug_is_accepted_anywhere_on_the_line(argv, debug):
    assert build_parser().parse_args(argv).debug is debug


def test_a_closed_output_pipe_ends_quietly(simulated_session, tmp_path):
    """`legcap inspect S | head -0`: the reader is gone before legcap writes."""
    with open(tmp_path / "stderr", "w+b") as err:
        process = subprocess.Popen(
            [sys.executable, "-m", "legcap", "inspect", str(simulated_session)],
            stdout=subprocess.PIPE, stderr=err, cwd=ROOT,
        )  # fmt: skip
        assert process.stdout is not None
        process.stdout.close()  # long before the interpreter has even imported legcap
        assert process.wait(timeout=120) == CLOSED_PIPE
        err.seek(0)
        assert err.read() == b""


# -- what a session holds is shown as text --------------------------------------------------------

PAYLOADS = {
    "script": "<script>alert('legcap')</script>",
    "iframe": '<iframe srcdoc="<script>parent.alert(1)</script>"></iframe>',
    "img": "<img src=x onerror=alert(1)>",
    "quote": '"><svg onload=alert(1)>',
}
#: A folder name cannot hold "/": a payload without one.
FOLDER_PAYLOAD = "x<img src=x onerror=alert(1)><iframe srcdoc=y>"


class _Elements(HTMLParser):
    """Every tag and attribute of a page, and its text."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: set[str] = set()
        self.attributes: set[str] = set()
        self.text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.add(tag)
        self.attributes.update(name for name, _ in attrs)

    def handle_data(self, data: str) -> None:
        self.text.append(data)


def _hostile_session(session: Path, tmp_path: Path) -> Path:
    """The session with a payload in its folder name and in every metadata field."""
    doc = yaml.safe_load((session / "session.yaml").read_text())
    p = list(PAYLOADS.values())
    doc["recording"].update(
        source=p[0], started=p[1], ended=p[2], time_base=p[3],
        subject={"id": p[0], "affected_side": p[1], "notes": p[2], p[3]: p[0]},
    )  # fmt: skip
    doc["events"] = [{"t_s": 1.0, "marker": p[1]}, {"t_s": 2.0, "kind": p[2], "marker": p[0]}]
    for j, seg in enumerate(SEGMENTS):
        doc["sensors"][seg]["device_tag"] = p[j % len(p)]
    doc["calibrations"] = [
        {
            "standing_s": [0.5, 3.5], "functional_s": [5.0, 15.0], "forward_from": p[3],
            "heading_note": p[0],
            "mounting": {seg: [1.0, 0.0, 0.0, 0.0] for seg in SEGMENTS},
        }
    ]  # fmt: skip
    (session / "session.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    return Path(shutil.move(session, tmp_path / FOLDER_PAYLOAD))


def test_the_report_shows_every_session_value_as_text(capsys, simulated_session_copy, tmp_path):
    session = _hostile_session(simulated_session_copy, tmp_path)
    out = tmp_path / "report.html"
    assert main(["report", str(session), "--out", str(out), "--quiet"]) == 0, capsys.readouterr()
    page = _Elements()
    page.feed(out.read_text())
    assert page.tags <= {
        "html", "head", "meta", "title", "style", "body", "h1", "h2", "p", "table", "tr", "th",
        "td", "svg", "text", "rect", "polyline",
    }  # fmt: skip
    assert not any(name.startswith("on") or name == "srcdoc" for name in page.attributes)
    text = "".join(page.text)
    for payload in [*PAYLOADS.values(), FOLDER_PAYLOAD]:
        assert payload in text, payload


def test_terminal_lines_show_control_characters_instead_of_obeying_them(
    capsys, simulated_session_copy, tmp_path
):
    named = Path(shutil.move(simulated_session_copy, tmp_path / "s\x1b]0;owned\x07\x1b[2J"))
    assert main(["inspect", str(named)]) == 0
    shown = capsys.readouterr().out
    assert "\x1b" not in shown and "\x07" not in shown
    assert "s\\x1b]0;owned\\x07\\x1b[2J" in shown
    line = one_error_line(capsys, ["evaluate", str(tmp_path / "gone\x1b[31m\nsecond line")])
    assert "\x1b" not in line and "gone\\x1b[31m\\x0asecond line" in line


def test_the_health_table_escapes_what_a_device_or_the_configuration_says():
    table = health_table([SensorHealth("pelvis", address="\x1b[2J", clock="\x9b31m", notify="\r")])
    assert table.count("\n") == 0
    assert "\x1b" not in table and "\x9b" not in table and "\r" not in table
    assert "\\x1b[2J" in table and "\\x9b31m" in table


def test_without_a_dashboard_the_environments_token_is_not_looked_at(
    capsys, simulated_session, monkeypatch
):
    monkeypatch.setenv("LEGCAP_TOKEN", "short")  # would be refused by a dashboard
    argv = ["replay", str(simulated_session), "--no-dashboard", "--duration", "0.3", "--quiet"]
    assert main(argv) == 0, capsys.readouterr().err
