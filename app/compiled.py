"""The numba shim: per-tick recursions and per-frame kinematics are compiled loops.

numba is a dependency (README, "Dependencies"); without it the same functions run as plain Python,
correct but slow. `cache=True` keeps the compiled code between runs.
"""

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is installed with legcap

    def njit(*args, **kwargs):  # type: ignore[no-untyped-def]
        return args[0] if args and callable(args[0]) else (lambda f: f)


__all__ = ["njit"]
