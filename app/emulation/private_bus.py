"""A private D-Bus message bus (`dbus-daemon`) for the emulated BlueZ.

bleak talks to BlueZ over the *system* bus. Tests, demos and benchmarks must not touch the
machine's real system bus (or need root to own `org.bluez` on it), so they start a bus of their
own, let the emulator own `org.bluez` there and point bleak at it with
`DBUS_SYSTEM_BUS_ADDRESS`::

    with private_bus() as address:
        ...  # start legcap.emulation.bluez --bus address; set DBUS_SYSTEM_BUS_ADDRESS=address

The bus runs as the calling user, listens on a Unix socket in a fresh temporary folder and its
policy lets any client of that bus own the names given (only `org.bluez` by default) and call
anyone. Leaving the `with` block stops the daemon and deletes the folder.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

__all__ = ["PrivateBusError", "bus_config", "private_bus", "use_as_system_bus"]

DEFAULT_OWN_NAMES = ("org.bluez",)
STARTUP_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 5.0


class PrivateBusError(RuntimeError):
    """The private dbus-daemon could not be started."""


def bus_config(socket_path: Path, own_names: Sequence[str] = DEFAULT_OWN_NAMES) -> str:
    """The dbus-daemon configuration of a private bus listening on `socket_path`.

    No `<user>` element (the daemon keeps the caller's identity), no service directories (no
    activation: the emulator is started explicitly) and no syslog. Owning a name is denied except
    for `own_names`, so a stray client cannot squat on names the emulator needs.
    """
    own_rules = "\n".join(f"    <allow own={quoteattr(name)}/>" for name in own_names)
    return f"""<!DOCTYPE busconfig PUBLIC "-//freedesktop//DTD D-Bus Bus Configuration 1.0//EN"
 "http://www.freedesktop.org/standards/dbus/1.0/busconfig.dtd">
<busconfig>
  <type>legcap-private</type>
  <listen>unix:path={socket_path}</listen>
  <auth>EXTERNAL</auth>
  <policy context="default">
    <allow user="*"/>
    <deny own="*"/>
{own_rules}
    <allow send_destination="*" eavesdrop="true"/>
    <allow receive_sender="*"/>
  </policy>
</busconfig>
"""


def _read_address(process: subprocess.Popen[bytes], log_path: Path, deadline: float) -> str:
    """The address dbus-daemon prints on stdout once it listens (`--print-address`)."""
    assert process.stdout is not None
    os.set_blocking(process.stdout.fileno(), False)
    buffer = b""
    while b"\n" not in buffer:
        if process.poll() is not None:
            raise PrivateBusError(
                f"dbus-daemon exited with status {process.returncode}: "
                + log_path.read_text(errors="replace").strip()
            )
        if time.monotonic() > deadline:
            raise PrivateBusError(f"dbus-daemon printed no address within {STARTUP_TIMEOUT_S} s")
        chunk = process.stdout.read()
        if chunk:
            buffer += chunk
        else:
            time.sleep(0.01)
    return buffer.split(b"\n", 1)[0].decode().strip()


def stop_process(process: subprocess.Popen[bytes], timeout_s: float = STOP_TIMEOUT_S) -> int:
    """SIGTERM (then SIGKILL after `timeout_s`), reap, close its stdout; the exit status."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    if process.stdout is not None:
        process.stdout.close()
    return process.returncode


@contextlib.contextmanager
def private_bus(
    own_names: Sequence[str] = DEFAULT_OWN_NAMES, executable: str | None = None
) -> Iterator[str]:
    """Run a private dbus-daemon for the duration of the block; yields its address.

    `executable` defaults to `dbus-daemon` on PATH. Raises `PrivateBusError` when the daemon is
    missing or does not come up; its stderr (kept in the temporary folder) is in the message.
    """
    daemon = executable or shutil.which("dbus-daemon")
    if daemon is None:
        raise PrivateBusError("dbus-daemon not found (install the Debian package dbus)")
    # A short path: Unix socket paths are limited to 107 bytes and $TMPDIR may be deep.
    folder = Path(tempfile.mkdtemp(prefix="legcap-bus-"))
    try:
        socket_path = folder / "bus"
        config_path = folder / "bus.conf"
        log_path = folder / "dbus-daemon.log"
        config_path.write_text(bus_config(socket_path, own_names))
        # stderr to a file: as root dbus-daemon complains that it cannot raise its fd limit,
        # which is harmless noise; the file is quoted if startup fails.
        with log_path.open("wb") as log:
            process = subprocess.Popen(
                [
                    daemon,
                    f"--config-file={config_path}",
                    "--nofork",
                    "--nopidfile",
                    "--print-address=1",
                ],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=log,
            )
        try:
            yield _read_address(process, log_path, time.monotonic() + STARTUP_TIMEOUT_S)
        finally:
            stop_process(process)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def use_as_system_bus(address: str) -> Iterator[None]:
    """Point this process's system-bus clients at `address` for the duration of the block.

    bleak's BlueZ backend finds the system bus only through the environment variable
    `DBUS_SYSTEM_BUS_ADDRESS`; its previous value (or its absence) comes back on exit.
    """
    previous = os.environ.get("DBUS_SYSTEM_BUS_ADDRESS")
    os.environ["DBUS_SYSTEM_BUS_ADDRESS"] = address
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop("DBUS_SYSTEM_BUS_ADDRESS", None)
        else:
            os.environ["DBUS_SYSTEM_BUS_ADDRESS"] = previous
