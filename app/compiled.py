"""The numba shim: per-tick recursions and per-frame kinematics are compiled loops.

numba is a dependency (README, "Dependencies"); without it the same functions run as plain Python,
correct but slow. `cache=True` keeps the compiled code between runs.
"""

from __future__ import annotations

from collections.abc import Callable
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


__all__ = ["njit"]
