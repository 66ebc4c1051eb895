"""A recording that fails says so at once and keeps what it has; the data folder.

A write error — a real tmpfs that fills (we run as root in CI: mounted here), or an injected
EIO from the file's write where mounting is not permitted — stops the recording at the pipeline's
next sample: session.yaml says `interrupted` with the OS's reason, the terminal hears one line,
the dashboard shows it (Session panel, a notification to operators), the stream goes on, and
what was written reads back with `inspect`, `evaluate` and `replay`. Names typed in the browser
stay inside the data folder.
"""

from __future__ import annotations

import asyncio
import errno
import os
import shutil
import stat
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml
import zstandard

from conftest import require
from legcap.bundled import DEMO_SESSION
from legcap.cli import main
from legcap.clock import VirtualClock
from legcap.config import SEGMENTS
from legcap.dashboard.panels import source_text
from legcap.datafolder import DataFolder, bare_name
from legcap.devtools.background import BackgroundReplay
from legcap.devtools.probe import ProbeClient
from legcap.errors import UserError
from legcap.formats.session import read_session
from legcap.pipeline import Pipeline
from legcap.processing import read_recordings
from legcap.recorder import SessionRecorder
from legcap.session_summary import summarise
from legcap.sources.replay import ReplaySource

NO_SPACE = os.strerror(errno.ENOSPC)
IO_ERROR = os.strerror(errno.EIO)


@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 256 kB tmpfs (root only), unmounted afterwards."""
    folder = tmp_path / "small"
    folder.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(folder)],
        capture_output=True, text=True,
    )  # fmt: skip
    require(mounted.returncode == 0, f"cannot mount a tmpfs: {mounted.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=True)


class WriteWatch:
    """Watches (and, with `fail_after`, breaks) a recorder's file writes from the writer thread
    (a full disk shows at the flush): after `fail_after` writes each further write raises EIO,
    as a failing disk does."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.fail_after, self.writes = fail_after, 0
        self.failed = threading.Event()

    def attach(self, recorder: SessionRecorder) -> None:
        for fh in recorder._files:  # the open CSV files (text file objects)
            fh.write = self._wrap(fh.write, counted=True)
            fh.flush = self._wrap(fh.flush, counted=False)

    def _wrap(self, call: Callable[..., object], counted: bool) -> Callable[..., object]:
        def watched(*args: object) -> object:
            self.writes += counted
            try:
                if counted and self.fail_after is not None and self.writes > self.fail_after:
                    raise OSError(errno.EIO, IO_ERROR)
                return call(*args)
            except OSError:
                self.failed.set()
                raise

        return watched


@pytest.fixture(params=["tmpfs that fills", "injected EIO"])
def failing_disk(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[Path, WriteWatch, str]:
    """Where to record, the watch on the writes, and the reason the OS will give."""
    if request.param == "tmpfs that fills":
        return request.getfixturevalue("small_tmpfs"), WriteWatch(), NO_SPACE
    return tmp_path, WriteWatch(fail_after=15), IO_ERROR


def _msgpack_part(frame: bytes) -> bytes:
    """The msgpack part of one of viser's websocket frames (zstd after two uint64 sizes)."""
    size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    return zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], size)


def _until(condition: Callable[[], bool], guard_s: float = 30.0) -> None:
    """Wait for `condition` (polling; `guard_s` only guards against a hang)."""
    deadline = time.monotonic() + guard_s
    while not condition():
        assert time.monotonic() < deadline, "hang guard"
        time.sleep(0.002)


def test_a_failed_write_is_told_at_the_next_sample_and_the_session_says_interrupted(
    simulated_session, failing_disk, capsys, tmp_path
):
    where, watch, reason = failing_disk
    sess = read_session(simulated_session)
    recordings = read_recordings(sess)
    clock = VirtualClock()
    replay = ReplaySource(recordings, sess.config, clock=clock)
    recorder = SessionRecorder(where / "rec", sess.config, source="test").open()
    watch.attach(recorder)
    told: list[tuple[int, str]] = []
    seen: dict[str, object] = {}

    class WatchedReplay:
        """The replay; once a write has failed, the next sample waits until the writer
        thread's job is over (the failure visible to any thread), then flows on."""

        config = sess.config

        async def drain(self):
            return await replay.drain()

        async def samples(self):
            async for item in replay.samples():
                if watch.failed.is_set() and "samples" not in seen:
                    await asyncio.to_thread(_until, lambda: recorder.failure is not None)
                    seen.update(samples=pipeline.samples, failure=recorder.failure)
                yield item

    pipeline = Pipeline(
        WatchedReplay(), sess.config, recorder=recorder, clock=clock,
        notice=lambda message: told.append((pipeline.samples, message)),
    )  # fmt: skip
    asyncio.run(pipeline.run())

    assert seen["failure"] == reason  # shown (dashboard, status) as soon as the write failed
    assert len(told) == 1  # the terminal's one line, at the very next sample
    at, message = told[0]
    assert at <= seen["samples"] + 1  # at the latest at the next sample
    assert message.startswith(f"recording to {where / 'rec'} stopped: {reason} (everything before")
    assert pipeline.frames == 1200 and pipeline.recorder is None  # the stream went on
    assert pipeline.failed_recordings == [recorder] and recorder.interrupted

    back = read_session(where / "rec")
    assert back.recording["state"] == "interrupted" and back.recording["reason"] == reason
    assert back.recording["kept_s"] > 0
    kept = read_recordings(back)
    assert all(0 < kept[seg].rows < recordings[seg].rows for seg in SEGMENTS)
    assert not (where / "rec" / ".legcap-reserve").exists()

    capsys.readouterr()
    assert main(["inspect", str(where / "rec")]) == 0
    assert "recording interrupted" in capsys.readouterr().out
    # evaluate scores against a reference, which a recording has not: give it the source's
    # (the recorded sensor files are what is read)
    rec_yaml = where / "rec" / "session.yaml"
    scored = tmp_path / "scored"
    shutil.copytree(where / "rec", scored)
    shutil.copy(simulated_session / "reference.csv", scored)
    (scored / "session.yaml").write_text(rec_yaml.read_text() + "reference: reference.csv\n")
    assert main(["evaluate", str(scored), "--quiet"]) == 0
    assert main(["replay", str(where / "rec"), "--no-dashboard", "--duration", "0.2",
                 "--quiet"]) == 0  # fmt: skip


def test_replay_record_onto_a_filling_disk_prints_one_line_and_exits_2(
    simulated_session, small_tmpfs, capsys
):
    out = small_tmpfs / "rec"
    code = main(
        ["replay", str(simulated_session), "--no-dashboard", "--quiet", "--speed", "8",
         "--record", str(out)]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and "internal error" not in err
    stopped = [line for line in err.splitlines() if "stopped: " + NO_SPACE in line]
    assert stopped[0].startswith(f"legcap: recording to {out} stopped: {NO_SPACE}")
    assert stopped[-1].startswith("legcap: error: recording to")
    assert read_session(out).recording["state"] == "interrupted"


def test_a_failure_of_session_yaml_itself_stops_the_recording(simulated_session, tmp_path):
    """A marker needs session.yaml rewritten: when that fails, the recording stops too."""
    sess = read_session(simulated_session)
    recorder = SessionRecorder(tmp_path / "rec", sess.config, source="test").open()
    (tmp_path / "rec" / "session.yaml.tmp").mkdir()  # the temporary file cannot be written
    recorder.add_event({"t_s": 1.0, "marker": "m"})
    recorder.maybe_flush(1.0)
    assert recorder.interrupted and "directory" in (recorder.failure or "")
    recorder.close()  # never raises for a failed write
    assert read_session(tmp_path / "rec").recording["state"] == "in_progress"  # still readable
    assert not recorder.yaml_updated and "could not be updated" in (recorder.failure_message or "")


def test_a_removed_session_folder_is_a_failed_write(simulated_session, tmp_path):
    sess = read_session(simulated_session)
    clock = VirtualClock()
    replay = ReplaySource(read_recordings(sess), sess.config, clock=clock)
    recorder = SessionRecorder(tmp_path / "rec", sess.config, source="test").open()
    told: list[str] = []

    def sink(frame):
        if frame.tick == 120:
            subprocess.run(["rm", "-rf", str(tmp_path / "rec")], check=True)

    pipeline = Pipeline(replay, sess.config, recorder=recorder, clock=clock, notice=told.append)
    pipeline.add_sink(sink, maxsize=100_000)
    asyncio.run(pipeline.run())
    assert len(told) == 1 and "the session folder was removed" in told[0]
    assert pipeline.frames == 1200


# -- the data folder ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name", ["../escape", "a/b", "a\\b", "..", ".hidden", "bell\x07", "tab\tname", "x" * 101]
)
def test_a_name_from_the_browser_must_be_a_bare_file_name(name):
    with pytest.raises(UserError, match="expected"):
        bare_name(name, "session name")


def test_empty_names_become_time_stamps_and_ordinary_names_pass():
    assert bare_name("  ", "save") is None and bare_name(None, "save") is None
    assert bare_name(" trial 1 (left) ", "save") == "trial 1 (left)"


def test_the_data_folder_is_created_private_and_a_loose_one_is_warned_about(tmp_path):
    data = DataFolder(tmp_path / "data")
    assert data.session("s1") == tmp_path / "data" / "sessions" / "s1"
    assert stat.S_IMODE((tmp_path / "data").stat().st_mode) == 0o700
    os.chmod(tmp_path / "data", 0o755)
    warnings: list[str] = []
    data.config_file("c", warn=warnings.append)
    assert warnings and "chmod 700" in warnings[0]


def test_the_option_wins_over_the_config_key_over_home(tmp_path, private_home):
    assert DataFolder.choose().root == private_home / "legcap"
    assert DataFolder.choose(None, "~/elsewhere").root == private_home / "elsewhere"
    assert DataFolder.choose(str(tmp_path), "~/elsewhere").root == tmp_path
    config = tmp_path / "c.yaml"
    config.write_text(f"data_dir: {tmp_path / 'from-config'}\n")
    assert main(["simulate", str(tmp_path / "x"), "--config", str(config), "--quiet"]) == 0
    config.write_text("data_dir: [1]\n")
    assert main(["evaluate", str(tmp_path / "x"), "--config", str(config)]) == 2


def test_record_name_goes_into_the_data_folder_and_a_path_stays_a_path(
    simulated_session, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    base = ["replay", str(simulated_session), "--no-dashboard", "--duration", "0.3"]
    assert main([*base, "--record", "trial", "--data-dir", "data"]) == 0
    assert "data folder: data" in capsys.readouterr().err
    assert read_session(tmp_path / "data" / "sessions" / "trial").recording["state"] == "complete"
    assert main([*base, "--quiet", "--record", "./here", "--data-dir", "data"]) == 0
    assert (tmp_path / "here" / "session.yaml").is_file()
    assert main([*base, "--quiet", "--record", "..", "--data-dir", "data"]) == 2


# -- the dashboard -----------------------------------------------------------------------------


def test_the_dashboard_records_and_saves_into_the_data_folder_and_refuses_other_names(
    private_home,
):
    with BackgroundReplay(DEMO_SESSION, token="operator-token-for-tests") as bg:
        d = bg.served.dashboard
        for bad in ("../out", "/tmp/x", "bad\x00name"):
            with pytest.raises(UserError, match="expected"):
                d.sources.start_recording(bad, {})
            with pytest.raises(UserError, match="expected"):
                d.parameters.save_config(bad)
        assert not (private_home / "legcap" / "sessions").exists() or not any(
            (private_home / "legcap" / "sessions").iterdir()
        )
        saved = Path(d.parameters.save_config("mine"))
        assert saved == private_home / "legcap" / "configs" / "mine.yaml"
        assert yaml.safe_load(saved.read_text())["rate_hz"] == 60
        stamped = Path(d.parameters.save_config(""))
        assert stamped.parent == saved.parent and stamped.name.startswith("config-")
        path = Path(d.sources.start_recording("", {"id": "P01"}))
        assert path.parent == private_home / "legcap" / "sessions"
        assert path.name.startswith("session-")
        assert stat.S_IMODE((private_home / "legcap").stat().st_mode) == 0o700
        d.sources.stop_recording()
    assert read_session(path).recording["state"] == "complete"


def test_the_dashboard_refuses_a_second_recording_while_the_command_records(private_home, tmp_path):
    """Regression: "Start recording" during `--record` opened a folder, then failed on the loop."""
    with BackgroundReplay(
        DEMO_SESSION, token="operator-token-for-tests", record=tmp_path / "by-the-command"
    ) as bg:
        with pytest.raises(UserError, match=r"already recording to .*by-the-command"):
            bg.served.dashboard.sources.start_recording("second", {})
    assert not (private_home / "legcap" / "sessions" / "second").exists()
    assert read_session(tmp_path / "by-the-command").recording["state"] == "complete"


def test_every_dashboard_shows_a_failed_recording_and_operators_are_notified(failing_disk):
    where, watch, reason = failing_disk
    with BackgroundReplay(DEMO_SESSION, token="operator-token-for-tests") as bg:
        d = bg.served.dashboard
        d.ctx.data = DataFolder(where)
        port, tokens = bg.served.proxy.port, bg.served.tokens

        async def watch_browsers() -> tuple[list[bytes], list[bytes]]:
            got: dict[str, list[bytes]] = {"operator": [], "viewer": []}

            async def browser(role: str, token: str) -> None:
                async with ProbeClient(f"ws://127.0.0.1:{port}/?token={token}") as c:
                    assert c.ws is not None
                    end = time.monotonic() + 60
                    while time.monotonic() < end and not got.get("done"):
                        try:
                            got[role].append(await asyncio.wait_for(c.ws.recv(), 0.5))
                        except TimeoutError:
                            continue

            async def operate() -> None:
                await asyncio.to_thread(_until, lambda: len(d.panels) == 2)
                bg.call(lambda: bg.source.set_speed(8.0))  # fills the tmpfs in about a second
                path = Path(await asyncio.to_thread(d.sources.start_recording, "trial", {}))
                await asyncio.to_thread(_until, lambda: bool(d.sources.recorder._files))
                watch.attach(d.sources.recorder)
                await asyncio.to_thread(_until, lambda: "stopped" in source_text(d))
                frames = d.frames_shown
                await asyncio.to_thread(_until, lambda: d.frames_shown > frames + 10)
                await asyncio.sleep(1.0)  # two panel refreshes: the notifications go out
                got["done"] = [path.as_posix().encode()]

            await asyncio.gather(
                browser("operator", tokens.operator), browser("viewer", tokens.viewer), operate()
            )
            return got["operator"], got["viewer"]

        operator, viewer = asyncio.run(watch_browsers())
        text = source_text(d)
    assert f"stopped: {reason}" in text and "Not recording." in text
    told = [m for m in map(_msgpack_part, operator) if b"Recording stopped" in m]
    assert told and reason.encode() in told[0]
    assert not any(b"Recording stopped" in m for m in map(_msgpack_part, viewer))
    back = read_session(where / "sessions" / "trial")
    assert back.recording["state"] == "interrupted" and back.recording["reason"] == reason


def test_a_recording_started_after_a_calibration_carries_it_and_is_listed_as_calibrated(
    private_home,
):
    """Regression (issue 14): a calibration applied before Start recording changed the stream but
    the session folder did not say so; the Sessions tab listed it as not calibrated."""
    turned = [0.9659258, 0.0, 0.0, 0.2588190]  # 30° about z
    entry = {"mounting": {seg: turned for seg in SEGMENTS}}
    with BackgroundReplay(DEMO_SESSION, token="operator-token-for-tests") as bg:
        d = bg.served.dashboard
        bg.call(lambda: d.pipeline.set_calibration(entry))
        _until(lambda: d.pipeline.calibration is not None)
        path = Path(d.sources.start_recording("calibrated", {"id": "P01"}))
        frames = d.frames_shown
        _until(lambda: d.frames_shown > frames + 120)  # two seconds recorded
        d.sources.stop_recording()
    session = read_session(path)
    assert session.calibrations == [entry]
    listed = summarise(path)
    assert listed.state == "ok" and listed.calibrated, listed
