"""How long `legcap demo` takes until its page answers: the first start after an install (numba
compiles the filter kernels) against the second (numba's cache is warm) — the peer, measured in
the same run.

    python bench/bench_startup.py [--runs 2] [-- COMMAND …]      # the benchmark
    python bench/bench_startup.py --check -- legcap demo --duration 8

The first start is made cold with a fresh, empty `NUMBA_CACHE_DIR` (what a new install has: no
cached kernels); the following starts reuse it. Each start adds `--port 0`, reads the operator
link the command prints, polls it until it answers HTTP 200 with an HTML page, and waits for the
command to end by itself (exit 0). `--check` runs the command once and exits 1 with one line if
the page never answers or the command fails (`.ci/wheel_check` uses it on the installed wheel).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request

LINK = re.compile(r"legcap dashboard: (http://\S+)")
DEFAULT_COMMAND = ["legcap", "demo", "--duration", "4"]


class StartFailed(RuntimeError):
    pass


def _page_answers(url: str) -> bool:
    """The operator link answers as a browser sees it: a cookie and a redirect, then the page."""
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
    try:
        with opener.open(url, timeout=5) as response:
            body = response.read(4096).decode("utf-8", "replace")
            return response.status == 200 and "<html" in body.lower()
    except OSError:
        return False


def time_until_page(command: list[str], env: dict[str, str], timeout_s: float = 300.0) -> float:
    """Seconds from starting `command --port 0` until its dashboard page answers; the command
    must then end by itself with exit code 0."""
    start = time.monotonic()
    proc = subprocess.Popen(
        [*command, "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    seen: list[str] = []
    url = None
    for line in proc.stdout:
        seen.append(line)
        if m := LINK.search(line):
            url = m.group(1)
            break
    if url is None:
        proc.wait(timeout=timeout_s)
        raise StartFailed(f"no dashboard link printed; output: {''.join(seen)[-400:]!r}")
    while not _page_answers(url):
        if time.monotonic() - start > timeout_s:
            proc.kill()
            raise StartFailed(f"{url} did not answer within {timeout_s:.0f} s")
        time.sleep(0.05)
    answered = time.monotonic() - start
    rest, _ = proc.communicate(timeout=timeout_s)
    if proc.returncode != 0:
        raise StartFailed(f"exit {proc.returncode}; output: {(''.join(seen) + rest)[-400:]!r}")
    return answered


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=2, help="starts in all (the first one cold)")
    p.add_argument("--check", action="store_true", help="one start; exit 1 if it fails")
    p.add_argument("command", nargs="*", help="the command (default: legcap demo --duration 4)")
    args = p.parse_args()
    command = args.command or DEFAULT_COMMAND
    if args.check:
        try:
            seconds = time_until_page(command, dict(os.environ))
        except StartFailed as e:
            print(f"start check: {' '.join(command)}: {e}")
            return 1
        print(f"start check: page answered after {seconds:.2f} s; {' '.join(command)} exited 0")
        return 0
    with tempfile.TemporaryDirectory(prefix="legcap-numba-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        times = [time_until_page(command, env) for _ in range(max(args.runs, 2))]
    first, warm = times[0], min(times[1:])
    print(f"command: {' '.join(command)} (page answering; numba cache fresh for the first start)")
    print(f"first start (compiles):      {first:6.2f} s")
    print(f"second start (cached) peer:  {warm:6.2f} s")
    print(f"ratio first / cached:        {first / warm:6.2f}×   (target ≤ 3×)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
