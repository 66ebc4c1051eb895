"""The numba shim's notice: a slow first load (compiling) is announced, a cached one is not."""

from __future__ import annotations

import threading

from legcap.compiled import COMPILING, announced_if_slow


def test_a_block_still_running_after_the_delay_is_announced_once():
    heard: list[str] = []
    said = threading.Event()

    def notice(message: str) -> None:
        heard.append(message)
        said.set()

    with announced_if_slow(notice, after_s=0.01):
        assert said.wait(timeout=30), "the notice never came while the block ran"
    assert heard == [COMPILING]


def test_a_quick_block_says_nothing_and_no_notice_is_fine():
    heard: list[str] = []
    with announced_if_slow(heard.append, after_s=30.0):
        pass
    with announced_if_slow(None):
        pass
    assert heard == []
