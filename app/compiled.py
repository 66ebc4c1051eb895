"""The numba shim: per-tick recursions and per-frame kinematics are compiled loops.

numba is a dependency (README, "Dependencies"); without it the same functions run as plain Python,
correct but slow. `cache=True` keeps the compiled code between runs.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar, overload

_F = TypeVar("_F", bound=Callable[..., Any])


@overload
def _uncompiled(function: _F, /) -> _F: ...
@overload
def _uncompiled(**options: Any) -> Callable[[_F], _F]: ...
def _uncompiled(function: _F | None = None, /, **options: Any) -> _F | Callable[[_F], _F]:
    """`njit` without numba: `@njit` and `@njit(cache=True, …)` leave the function as it is."""
    if function is not None:
        return function

    def keep(f: _F) -> _F:
        return f

    return keep


if TYPE_CHECKING:
    # numba has no type information; a compiled function is called exactly like the Python one,
    # which is what the fallback's signature says.
    njit = _uncompiled
else:
    try:
        from numba import njit
    except ImportError:  # pragma: no cover - numba is installed with legcap
        njit = _uncompiled


#: What the terminal says while numba compiles the kernels (the first run after an install).
COMPILING = "compiling the filter once, a few seconds (numba keeps it for the next runs)"


@contextlib.contextmanager
def announced_if_slow(
    notice: Callable[[str], None] | None, message: str = COMPILING, after_s: float = 1.5
) -> Iterator[None]:
    """Say `message` through `notice` if the block is still running after `after_s` (s).

    Loading cached kernels takes up to ~0.8 s on a busy 2-core machine and says nothing;
    compiling them after an install
    takes seconds, and the user is told why the start is slow while it happens. numba gives no
    public way to ask whether a call will hit its cache, so the time decides.
    """
    if notice is None:
        yield
        return
    timer = threading.Timer(after_s, notice, args=(message,))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


__all__ = ["COMPILING", "announced_if_slow", "njit"]
