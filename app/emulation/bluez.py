"""An emulated BlueZ with Xsens DOT sensors, served on a D-Bus bus for bleak's BlueZ backend.

Run it in its own process on a private bus (legcap.emulation.private_bus)::

    python -m legcap.emulation.bluez --bus ADDRESS --devices 5 [--rate 60] [--loss 0.02] ...

or from Python with `EmulatorProcess` (a context manager that waits until it is ready). It owns
`org.bluez` on that bus and exports what bleak 3.1 reads from a real bluetoothd. The parts:

* legcap.emulation.bluez_emulator: the adapter, discovery, devices and connections
  (`BlueZEmulator`);
* legcap.emulation.bluez_gatt: a connected DOT's GATT objects, reads, writes and its Custom
  mode 3 stream;
* legcap.emulation.bluez_notify: notifications, by StartNotify (`Value` PropertiesChanged
  signals, bleak's default) or AcquireNotify (one SOCK_SEQPACKET packet per notification on a
  socket handed over by D-Bus unix-fd passing: bleak with `bluez={"use_start_notify": False}`),
  and how a device can misbehave with it (`--acquire-notify`);
* legcap.emulation.bluez_dot: the DOT's state, GATT table and synthetic motion (`BluezDot`);
* legcap.emulation.bluez_control: the control interface for tests and fault injection
  (`org.legcap.Emulator1`; `EmulatorControl` calls it);
* legcap.emulation.dbus_objects: D-Bus names, errors and the object tree.

The motion is a smooth synthetic rotation per device (`SyntheticMotion`); any callable
`t -> (quaternion, gyroscope deg/s)` can replace it (`Motion`). Payloads are built with
legcap.ble, the modules the acquisition parses them with.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

from dbus_fast.aio import MessageBus

from legcap.ble.configuration import OUTPUT_RATES_HZ
from legcap.emulation.bluez_dot import ACQUIRE_NOTIFY_MODES, DEFAULT_NAME, BluezDot, device_address
from legcap.emulation.bluez_emulator import BlueZEmulator
from legcap.emulation.dbus_objects import BLUEZ_SERVICE
from legcap.emulation.dots import Radio
from legcap.emulation.private_bus import stop_process


async def serve(args: argparse.Namespace) -> int:
    """Run the emulator until SIGTERM/SIGINT or Shutdown(); 0 on a clean stop."""
    tags = [t.strip() for t in args.tags.split(",")] if args.tags else []
    if tags and len(tags) != args.devices:
        print(
            f"bluez_emulator: --tags names {len(tags)} devices, not {args.devices}", file=sys.stderr
        )
        return 2
    dots = [
        BluezDot(
            index,
            rate_hz=args.rate,
            tag=tags[index - 1] if tags else DEFAULT_NAME,
            name=args.name,
            clock_start_us=args.clock_start,
            loss=args.loss,
            seed=args.seed,
            acquire_notify=args.acquire_notify,
        )
        for index in range(1, args.devices + 1)
    ]
    truth = open(args.truth, "w") if args.truth else None  # closed below
    for dot in dots:
        if args.radio != "none":
            rng = random.Random(args.seed * 7919 + dot.index)
            dot.radio = Radio.typical(rng, backlog=args.radio == "typical",
                                      drift=args.radio == "typical")  # fmt: skip
        dot.truth = truth
    # Unix fds negotiated: AcquireNotify replies carry a socket.
    bus = MessageBus(bus_address=args.bus, negotiate_unix_fd=True)
    await bus.connect()
    try:
        emulator = BlueZEmulator(
            bus,
            dots,
            connect_delay_s=args.connect_delay,
            advertising_interval_s=args.advertising_interval,
        )
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(signum, emulator.stopped.set)
        try:
            await emulator.start()
        except RuntimeError as error:
            print(f"bluez_emulator: {error}", file=sys.stderr)
            return 1
        print("ready", flush=True)
        await emulator.stopped.wait()
        await emulator.close()
        if truth is not None:
            truth.close()
        with contextlib.suppress(Exception):
            await bus.release_name(BLUEZ_SERVICE)
        return 0
    finally:
        bus.disconnect()
        with contextlib.suppress(Exception):
            await bus.wait_for_disconnect()  # type: ignore[no-untyped-call]  # dbus-fast leaves it unannotated


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m legcap.emulation.bluez",
        description="An emulated BlueZ with Xsens DOT sensors on a (private) D-Bus bus.",
    )
    parser.add_argument("--bus", required=True, help="D-Bus address to serve on (unix:path=…)")
    parser.add_argument("--devices", type=int, default=5, help="number of DOTs (default 5)")
    parser.add_argument(
        "--rate", type=int, default=60, choices=OUTPUT_RATES_HZ, help="output rate, Hz"
    )
    parser.add_argument("--loss", type=float, default=0.0, help="fraction of notifications lost")
    parser.add_argument("--seed", type=int, default=0, help="seed of loss, RSSI and clock starts")
    parser.add_argument("--tags", help="comma-separated device tags (default: 'Xsens DOT')")
    parser.add_argument(
        "--name", default=DEFAULT_NAME, help="advertised name (default 'Xsens DOT')"
    )
    parser.add_argument(
        "--clock-start",
        type=int,
        help="sensor clock at emulator start, µs (default: random per device)",
    )
    parser.add_argument(
        "--acquire-notify",
        default="accept",
        choices=ACQUIRE_NOTIFY_MODES,
        help="how AcquireNotify is answered (default accept, as BlueZ does)",
    )
    parser.add_argument(
        "--radio",
        default="none",
        choices=("none", "bursts", "typical"),
        help="connection-event delivery: bursts (interval 7.5–50 ms per device) or typical "
        "(also a backlog ≤ 2 s after subscribing, drift ±100 ppm, jitter ≤ 2 ms); default none",
    )
    parser.add_argument("--truth", help="with --radio: log each delivered sample's true time here")
    parser.add_argument("--connect-delay", type=float, default=0.1, help="seconds per connection")
    parser.add_argument("--advertising-interval", type=float, default=0.1, help="seconds")
    parser.add_argument("-v", "--verbose", action="store_true", help="log to stderr")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    args = _parser().parse_args(argv)
    if not 1 <= args.devices <= 255:
        print("bluez_emulator: --devices must be within 1..255", file=sys.stderr)
        return 2
    if not 0.0 <= args.loss <= 1.0:
        print("bluez_emulator: --loss must be within [0, 1]", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="bluez_emulator %(levelname)s %(message)s",
    )
    return asyncio.run(serve(args))


class EmulatorProcess:
    """The emulator as a child process; a context manager that waits for its "ready" line.

    Its stderr is inherited (pytest shows it with a failing test); its stdout carries only the
    ready line.
    """

    def __init__(
        self,
        bus_address: str,
        devices: int = 5,
        *,
        args: Sequence[str] = (),
        ready_timeout_s: float = 20.0,
    ) -> None:
        self.bus_address = bus_address
        self.devices = devices
        self.addresses = [device_address(k) for k in range(1, devices + 1)]
        self.command = [
            sys.executable,
            "-m",
            "legcap.emulation.bluez",
            "--bus",
            bus_address,
            "--devices",
            str(devices),
            *args,
        ]
        self.ready_timeout_s = ready_timeout_s
        self.process: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> EmulatorProcess:
        self.process = subprocess.Popen(
            self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE
        )
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _wait_ready(self) -> None:
        assert self.process is not None and self.process.stdout is not None
        os.set_blocking(self.process.stdout.fileno(), False)
        deadline = time.monotonic() + self.ready_timeout_s
        buffer = b""
        while b"\n" not in buffer:
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"the BlueZ emulator exited with status {self.process.returncode}"
                )
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"the BlueZ emulator was not ready within {self.ready_timeout_s} s"
                )
            chunk = self.process.stdout.read()
            if chunk:
                buffer += chunk
            else:
                time.sleep(0.01)
        if not buffer.startswith(b"ready"):
            raise RuntimeError(f"unexpected output of the BlueZ emulator: {buffer!r}")

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM (then SIGKILL after `timeout_s`), reap; the exit status (0: clean)."""
        if self.process is None:
            return 0
        return stop_process(self.process, timeout_s)


if __name__ == "__main__":
    sys.exit(main())
