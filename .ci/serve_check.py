"""Run a legcap command that serves the dashboard and check that its page answers.

    python .ci/serve_check.py legcap demo --duration 8

Adds `--port 0`, reads the operator link the command prints, fetches the page (HTTP 200 with an
HTML body) and waits for the command to end by itself with exit code 0. Prints the seconds from
the start until the page answered. Exit 1 with one line when anything fails.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
import urllib.request

LINK = re.compile(r"legcap dashboard: (http://\S+)")


def main(command: list[str], timeout_s: float = 180.0) -> int:
    start = time.monotonic()
    proc = subprocess.Popen(
        [*command, "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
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
        print(f"serve check: no dashboard link printed; output: {''.join(seen)[-400:]}")
        return 1
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as response:
                body = response.read(4096).decode("utf-8", "replace")
            if response.status == 200 and "<html" in body.lower():
                break
        except OSError:
            pass
        if time.monotonic() - start > timeout_s:
            proc.kill()
            print(f"serve check: {url} did not answer within {timeout_s:.0f} s")
            return 1
        time.sleep(0.05)
    answered = time.monotonic() - start
    rest, _ = proc.communicate(timeout=timeout_s)
    if proc.returncode != 0:
        print(f"serve check: exit {proc.returncode}; output: {(''.join(seen) + rest)[-400:]}")
        return 1
    print(f"serve check: page answered after {answered:.2f} s; {' '.join(command)} exited 0")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
