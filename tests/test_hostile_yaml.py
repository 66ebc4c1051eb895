"""Hostile YAML and session folders: every mistake or attack is one line, bounded work.

Configurations and session files are read by one reader (app/formats/yamlfile.py): no anchors or
aliases, bounded size, depth and number of values, numbers as people write them; the values are
checked for type and range (app/config.py, app/formats/session.py); a session's files must be
regular files inside its folder.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path

import pytest

from legcap.cli import main
from legcap.config import NOISE_RANGE, load_config
from legcap.errors import UserError
from legcap.formats import yamlfile
from legcap.formats.session import read_session
from legcap.qkf import steady_gain


def alias_bomb(levels: int = 12, fan_out: int = 10) -> str:
    """'Billion laughs': `fan_out ** levels` strings in about 1.5 kB of YAML, as a `recording`
    mapping whose last key refers to the level below it `fan_out` times, and so on."""
    lines = ["recording:", "  laugh00: &laugh00 [" + ", ".join(['"lol"'] * fan_out) + "]"]
    for i in range(1, levels):
        lines.append(
            f"  laugh{i:02}: &laugh{i:02} [" + ", ".join([f"*laugh{i - 1:02}"] * fan_out) + "]"
        )
    return "\n".join(lines) + "\n"


def one_error_line(capsys: pytest.CaptureFixture[str], code: int) -> str:
    """The single `legcap: error:` line of a command that failed as a user error."""
    out = capsys.readouterr()
    assert code == 2, out
    lines = out.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("legcap: error: "), out.err
    assert "Traceback" not in out.err and len(lines[0]) < 400
    return lines[0]


@pytest.fixture
def composed(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """`[n]`: the values (nodes) the YAML reader started to compose, all reads together."""
    count = [0]
    compose = yamlfile.BoundedLoader.compose_node

    def counting(self: yamlfile.BoundedLoader, parent: object, index: object) -> object:
        count[0] += 1
        return compose(self, parent, index)

    monkeypatch.setattr(yamlfile.BoundedLoader, "compose_node", counting)
    return count


# -- the alias bomb -------------------------------------------------------------------------------


def test_the_alias_bomb_is_small_text_and_would_be_ten_to_the_twelve_strings():
    text = alias_bomb()
    assert 1400 < len(text.encode()) < 1800
    assert text.count("*laugh") == 11 * 10


@pytest.mark.parametrize("command", ["evaluate", "replay"])
def test_an_alias_bomb_session_is_refused_in_one_line_before_any_expansion(
    simulated_session_copy, capsys, command, composed
):
    yaml_path = simulated_session_copy / "session.yaml"
    text = yaml_path.read_text().replace("recording:\n", "recording_before:\n", 1)
    yaml_path.write_text(text + alias_bomb())
    argv = [command, str(simulated_session_copy)]
    code = main([*argv, "--no-dashboard"] if command == "replay" else argv)
    line = one_error_line(capsys, code)
    first_anchor = text.count("\n") + 2
    assert line == (
        f"legcap: error: {yaml_path}: line {first_anchor}: "
        "YAML anchors and aliases (&, *) are not accepted"
    )
    # The default configuration (about 60 values) and the session file up to its first anchor:
    # nothing of the 10¹² strings the aliases stand for.
    assert composed[0] < 1000


def test_an_alias_bomb_config_is_refused_at_its_first_anchor(
    simulated_session, tmp_path, capsys, composed
):
    config = tmp_path / "bomb.yaml"
    config.write_text(alias_bomb())
    code = main(["evaluate", str(simulated_session), "--config", str(config)])
    assert one_error_line(capsys, code) == (
        f"legcap: error: {config}: line 2: YAML anchors and aliases (&, *) are not accepted"
    )
    # the top-level mapping, `recording`, its mapping, `l0` and the anchored list, refused
    assert composed == [5]


def test_a_merge_key_needs_an_alias_so_it_is_refused_too(tmp_path):
    config = tmp_path / "merge.yaml"
    config.write_text("base: &b {G: 1.0e-6}\nfilter:\n  <<: *b\n")
    with pytest.raises(UserError, match=r"merge\.yaml: line 1: YAML anchors and aliases"):
        load_config(config)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a: " + "[" * 100 + "]" * 100 + "\n", r"line 1: nested deeper than 32 levels"),
        ("a: [" + "1, " * 2000 + "1]\n", r"line 1: more than 1000 values"),
        ("rate_hz: " + "7" * 5000 + "\n", r"line 1: an integer of 5000 digits \(at most 100"),
        ("a: !!python/object/apply:os.system [true]\n", r"line 1: not valid YAML \(could not"),
    ],
    ids=["deep", "many values", "5000-digit int", "python tag"],
)
def test_a_file_the_reader_does_not_accept_is_one_line_with_its_line(
    tmp_path, monkeypatch, text, message
):
    monkeypatch.setattr(yamlfile, "MAX_NODES", 1000)  # the same check as at 100 000, faster
    config = tmp_path / "c.yaml"
    config.write_text(text)
    with pytest.raises(UserError, match=r"c\.yaml: " + message) as info:
        load_config(config)
    assert len(str(info.value)) < len(str(config)) + 150


def test_a_file_over_one_megabyte_is_refused_before_parsing(tmp_path, composed):
    config = tmp_path / "big.yaml"
    config.write_text("# " + "x" * yamlfile.MAX_BYTES + "\n")
    with pytest.raises(UserError, match=r"big\.yaml: larger than 1048576 bytes; refused"):
        load_config(config)
    assert composed == [0]


@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_a_config_that_is_not_a_regular_file_is_refused_without_reading(tmp_path, kind):
    path = tmp_path / "c.yaml"
    if kind == "fifo":
        os.mkfifo(path)  # opening it for reading would wait for a writer for ever
    elif kind == "device":
        path.symlink_to("/dev/zero")  # reading it never ends
    else:
        path.mkdir()
    with pytest.raises(UserError, match=r"c\.yaml: not a regular file \(expected a YAML file\)"):
        load_config(path)


# -- numbers ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("written", "value"),
    [("1e-6", 1e-6), ("1e3", 1000.0), (".5", 0.5), ("5.", 5.0), ("-2E-3", -0.002),
     ("+1e6", 1e6), ("1.5e3", 1500.0), ("1.0e-6", 1e-6), ("60", 60), ("1_000", 1000)],
)  # fmt: skip
def test_numbers_are_read_as_people_write_them(written, value):
    data = yamlfile.load_yaml(f"x: {written}\n")
    assert data["x"] == value and type(data["x"]) is type(value)


@pytest.mark.parametrize("written", ["1e", "e5", "1e-", "1.2.3", "0x", "'1e-6'"])
def test_text_that_is_not_a_number_stays_text(written):
    data = yamlfile.load_yaml(f"x: {written}\n")
    assert isinstance(data["x"], str)


def test_a_config_with_exponent_numbers_gives_those_floats(tmp_path):
    config = tmp_path / "c.yaml"
    config.write_text("rate_hz: 6e1\nfilter: {G: 1e-6, R: 4e-4, max_gap_s: 5e-1}\n")
    cfg = load_config(config)
    assert (cfg.rate_hz, cfg.filter.G, cfg.filter.R, cfg.filter.max_gap_s) == (
        60.0,
        1e-6,
        4e-4,
        0.5,
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("rate_hz: .nan", r"rate_hz: expected a finite number \(a rate in Hz from 1 to 1000\), got nan"),
        ("rate_hz: .inf", r"rate_hz: expected a finite number .*, got inf"),
        ("rate_hz: nan", r"rate_hz: expected a rate in Hz from 1 to 1000, got 'nan'"),
        ("rate_hz: 1e-300", r"rate_hz: expected a rate in Hz from 1 to 1000, got 1e-300"),
        ("rate_hz: " + "9" * 5000, r"line 1: an integer of 5000 digits"),
        ("rate_hz: " + "9" * 400 + ".0", r"rate_hz: expected a finite number .*, got inf"),
        ("filter: {G: 1e300, R: 1e-300}", r"filter\.G: expected a variance from 1e-12 to 1000"),
        ("filter: {R: 1e-300}", r"filter\.R: expected a variance from 1e-12 to 1000"),
        ("filter: {G: [1e-6, 1e-6, -inf, 1e-6]}", r"filter\.G: expected a variance"),
        ("body: {thigh_length_m: {left: 1e3}}", r"thigh_length_m\.left: expected a segment length in metres, 0\.05 to 1\.5"),
        ("body: {hip_position_m: {left: [0, .nan, 0]}}", r"hip_position_m\.left: expected a finite number"),
        ("filter: {max_gap_s: 1e9}", r"max_gap_s: expected seconds > 0, at most 3600"),
        ("rate_hz: '" + "x" * 10_000 + "'", r"rate_hz: expected a rate in Hz from 1 to 1000, got 'x{70,}…$"),
    ],
    ids=["nan", "inf", "nan text", "rate 1e-300", "5000-digit int", "overflowing float", "G 1e300",
         "R 1e-300", "-inf in a diagonal", "thigh 1 km", "nan hip", "gap 30 years", "long text"],
)  # fmt: skip
def test_a_value_out_of_range_in_a_config_is_one_line(
    simulated_session, tmp_path, capsys, text, message
):
    config = tmp_path / "c.yaml"
    config.write_text(text + "\n")
    line = one_error_line(
        capsys, main(["evaluate", str(simulated_session), "--config", str(config)])
    )
    assert line.startswith(f"legcap: error: {config}: ")
    assert len(line) < len(str(config)) + 200
    assert re.search(message, line), line


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--G", "1e300", "--R", "1e-300"], r"--G: expected a variance from 1e-12 to 1000 or a list of four, got 1e\+300"),
        (["--R", "1e-300"], r"--R: expected a variance from 1e-12 to 1000"),
        (["--G", "nan"], r"--G: expected a finite number"),
        (["--G", "inf,1e-6,1e-6,1e-6"], r"--G: expected a finite number"),
        (["--G", "1" * 5000], r"--G: expected a finite number .*, got inf"),
    ],
    ids=["G 1e300", "R 1e-300", "nan", "inf diagonal", "5000 digits"],
)  # fmt: skip
def test_a_noise_option_out_of_range_is_one_line(simulated_session, capsys, options, message):
    line = one_error_line(capsys, main(["evaluate", str(simulated_session), *options]))
    assert re.search(message, line), line


def test_the_noise_range_keeps_the_steady_gain_finite():
    low, high = NOISE_RANGE
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow warning included
        for g_over_r in (high / low, low / high, 1.0):
            k = steady_gain(g_over_r, omega_rad_s=20.0)
            assert math.isfinite(k) and 0.0 < k <= 1.0


# -- a session's files stay inside its folder --------------------------------------------------------


def _set(session: Path, old: str, new: str) -> Path:
    yaml_path = session / "session.yaml"
    text = yaml_path.read_text()
    assert old in text
    yaml_path.write_text(text.replace(old, new, 1))
    return yaml_path


@pytest.mark.parametrize(
    ("key", "make", "message"),
    [
        ("file: pelvis.csv", lambda s: "/etc/passwd", r"sensors\.pelvis\.file: expected a file name inside the session folder, got '/etc/passwd'"),
        ("file: pelvis.csv", lambda s: "../outside.csv", r"sensors\.pelvis\.file: expected a file name inside the session folder"),
        ("file: pelvis.csv", lambda s: _link(s, "p.csv", s.parent / "outside.csv"), r"sensors\.pelvis\.file: p\.csv leads outside"),
        ("file: pelvis.csv", lambda s: _fifo(s, "f.csv"), r"sensors\.pelvis\.file: f\.csv is not a regular file"),
        ("file: pelvis.csv", lambda s: _link(s, "z.csv", Path("/dev/zero")), r"sensors\.pelvis\.file: z\.csv leads outside"),
        ("reference: reference.csv", lambda s: "/etc/passwd", r"reference: expected the name of a file in .*got '/etc/passwd'"),
        ("reference: reference.csv", lambda s: "..", r"reference: expected the name of a file in .*got '\.\.'"),
        ("reference: reference.csv", lambda s: _link(s, "r.csv", s.parent / "outside.csv"), r"reference: r\.csv leads outside"),
        ("reference: reference.csv", lambda s: _fifo(s, "r.csv"), r"reference: r\.csv is not a regular file"),
        ("reference: reference.csv", lambda s: _link(s, "loop", s / "loop"), r"reference: loop: cannot be resolved"),
        ("reference: reference.csv", lambda s: "[reference.csv]", r"reference: expected the name of a file .*got a list of 1 items"),
    ],
    ids=["absolute", "dot-dot", "symlink out", "fifo", "device", "absolute reference",
         "dot-dot reference", "symlink reference", "fifo reference", "symlink loop", "list"],
)  # fmt: skip
def test_a_session_file_outside_the_folder_or_not_regular_is_one_line(
    simulated_session_copy, capsys, key, make, message
):
    (simulated_session_copy.parent / "outside.csv").write_text("not the patient's data\n")
    name = make(simulated_session_copy)
    yaml_path = _set(simulated_session_copy, key, key.split(":")[0] + ": " + name)
    line = one_error_line(capsys, main(["evaluate", str(simulated_session_copy)]))
    assert line.startswith(f"legcap: error: {yaml_path}: ")
    assert re.search(message, line), line


def _link(session: Path, name: str, target: Path) -> str:
    (session / name).symlink_to(target)
    return name


def _fifo(session: Path, name: str) -> str:
    os.mkfifo(session / name)
    return name


def test_a_symlink_to_another_file_of_the_folder_is_a_file_of_the_folder(simulated_session_copy):
    shutil.move(simulated_session_copy / "pelvis.csv", simulated_session_copy / "raw_pelvis.csv")
    (simulated_session_copy / "pelvis.csv").symlink_to("raw_pelvis.csv")
    assert read_session(simulated_session_copy).read_sensor("pelvis").rows > 0


# -- every other field is checked when the session is read ---------------------------------------


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("events: []", "events: nope", r"events: expected a list, got 'nope'"),
        ("events: []", "events: [{t_s: [1, 2]}]", r"events\[0\]\.t_s: expected a time in seconds, got a list of 2 items"),
        ("events: []", "events: [{t_s: 1.0, marker: {a: 1}}]", r"events\[0\]\.marker: expected a text value, got a dict of 1 items"),
        ("calibrations: []", "calibrations: {a: 1}", r"calibrations: expected a list, got a dict of 1 items"),
        ("calibrations: []", "calibrations: [5]", r"calibrations\[0\]: expected a mapping of names to values, got 5"),
        ("calibrations: []", "calibrations: [{mounting: {pelvis: [1, 0, 0, " + "1" * 5000 + "]}}]", r"line \d+: an integer of 5000 digits"),
        ("calibrations: []", "calibrations: [{mounting: {pelvis: [.nan, 0, 0, 0], thigh_left: [1, 0, 0, 0], thigh_right: [1, 0, 0, 0], shank_left: [1, 0, 0, 0], shank_right: [1, 0, 0, 0]}}]",
         r"calibrations\[0\]\.mounting\.pelvis: expected a finite number"),
        ("calibrations: []", "calibrations: [{mounting: {pelvis: [0, 0, 0, 0], thigh_left: [1, 0, 0, 0], thigh_right: [1, 0, 0, 0], shank_left: [1, 0, 0, 0], shank_right: [1, 0, 0, 0]}}]",
         r"calibrations\[0\]\.mounting\.pelvis: expected a unit quaternion \[w, x, y, z\] of norm 1"),
        ("calibrations: []", "calibrations: [{standing_s: [5, 1], mounting: {pelvis: [1, 0, 0, 0], thigh_left: [1, 0, 0, 0], thigh_right: [1, 0, 0, 0], shank_left: [1, 0, 0, 0], shank_right: [1, 0, 0, 0]}}]",
         r"calibrations\[0\]\.standing_s: expected \[start, end\] in seconds, 0 ≤ start < end, got a list of 2 items"),
        ("  state: complete", "  state: [complete]", r"recording\.state: expected a text value, got a list of 1 items"),
        ("recording:\n", "recording:\n  subject: [p01]\n", r"recording\.subject: expected a mapping of names to values"),
        ("recording:\n", "recording:\n  true_mounting: [1, 2]\n", r"recording\.true_mounting: expected a list of 5×4 finite numbers"),
        ("  pelvis:\n", "  5:\n", r"sensors\.5: expected one of the keys pelvis"),
        ("  pelvis:\n", "  '" + "p" * 1000 + "':\n", r"sensors\.'p{30,}…: expected one of the keys pelvis"),
        ("mounting: [1.0, 0.0, 0.0, 0.0]", "mounting: {w: 1}", r"sensors\.pelvis\.mounting: expected a unit quaternion .*, got a dict of 1 items"),
    ],
    ids=["events text", "event time list", "marker mapping", "calibrations mapping", "calibration number",
         "5000-digit int", "nan mounting", "zero mounting", "standing backwards", "state list",
         "subject list", "true_mounting short", "number as segment", "long segment name", "mounting mapping"],
)  # fmt: skip
def test_a_wrong_type_in_a_session_file_is_one_line_at_read_time(
    simulated_session_copy, capsys, old, new, message
):
    yaml_path = _set(simulated_session_copy, old, new)
    line = one_error_line(capsys, main(["evaluate", str(simulated_session_copy)]))
    assert line.startswith(f"legcap: error: {yaml_path}: ")
    assert len(line) < len(str(yaml_path)) + 250
    assert re.search(message, line), line


# -- a session's CSV files: a line beyond reason is one bad line --------------------------------


def _replace_first_data_row(csv: Path, edit: Callable[[list[str]], list[str]]) -> int:
    """Apply `edit` to the fields of the first data row of `csv`; its line number."""
    lines = csv.read_text().split("\n")
    no = next(i for i, ln in enumerate(lines) if ln[:1].isdigit())
    lines[no] = ",".join(edit(lines[no].split(",")))
    csv.write_text("\n".join(lines))
    return no + 1


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda f: [*f[:2], "1" * 400, *f[3:]], r"a field is not a finite number \(Quat_W: '1{20}'\)"),
        (lambda f: [*f[:2], "1" * 5000, *f[3:]], r"a line of 5\d{3} characters \(at most 4096\)"),
        (lambda f: [*f[:-1], f[-1] + "9" * 2_000_000], r"a line of 2000\d{3} characters \(at most 4096\)"),
    ],
    ids=["400-digit number", "5000-digit number", "2 MB line"],
)  # fmt: skip
def test_a_sensor_line_with_an_absurd_number_or_length_is_one_bad_line(
    simulated_session_copy, edit, reason
):
    session = read_session(simulated_session_copy)
    rows = session.read_sensor("pelvis").rows
    no = _replace_first_data_row(session.sensor_file("pelvis"), edit)
    recording = session.read_sensor("pelvis")
    assert recording.rows == rows - 1
    assert [n for n, _ in recording.bad_lines] == [no]
    assert re.fullmatch(reason, recording.bad_lines[0][1]), recording.bad_lines


def test_a_reference_with_a_5000_digit_number_is_one_line(simulated_session_copy):
    session = read_session(simulated_session_copy)
    no = _replace_first_data_row(
        simulated_session_copy / "reference.csv", lambda f: [f[0], "1" * 5000, *f[2:]]
    )
    with pytest.raises(
        UserError, match=rf"reference\.csv: line {no}: a field is not a finite number$"
    ):
        session.read_reference()


@pytest.mark.parametrize("text", ["2e3", "1e-6", "+1E6", ".5e1", "60", ".inf", "yes"])
def test_text_that_reads_as_a_number_is_written_quoted_and_reads_back_as_text(text):
    out = io.StringIO()
    yamlfile.dump_yaml({"subject": {"id": text}}, out)
    assert yamlfile.load_yaml(out.getvalue()) == {"subject": {"id": text}}


def test_a_value_shared_by_two_keys_is_written_twice_and_reads_back():
    """Regression (issue 14): PyYAML wrote an anchor and an alias for a list shared by the five
    segments of a calibration, and our own reader (rightly) refused the session it had written."""
    shared = [0.96, 0.0, 0.0, 0.26]
    out = io.StringIO()
    yamlfile.dump_yaml({"mounting": {"pelvis": shared, "thigh_left": shared}}, out)
    assert "&" not in out.getvalue() and "*" not in out.getvalue()
    assert yamlfile.load_yaml(out.getvalue()) == {
        "mounting": {"pelvis": shared, "thigh_left": shared}
    }
