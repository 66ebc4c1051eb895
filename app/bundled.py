"""The data that ships inside the package: the default configuration and the bundled recordings.

Both are package data (`legcap.static_configs`, `legcap.recordings`; pyproject.toml lists every
file), so they are found the same way from a source checkout, an editable install or a wheel, from
any working directory.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The bundled recordings (folder names under `legcap.recordings`), each with its README/licence.
RECORDINGS = ("sim_pedalling_60s", "sim_guided_40s", "qmt_legs", "allwillcome_5dot")

#: The session `legcap demo` replays: simulated pedalling with reference truth.
DEMO_RECORDING = "sim_pedalling_60s"


def _folder(package: str) -> Path:
    # Installed packages live on the file system (wheels are unpacked), so the resource root is a
    # real directory that the session reader and the config loader can open by path.
    return Path(str(files(package)))


def default_config_path() -> Path:
    """`static_configs/default.yaml` as installed."""
    return _folder("legcap.static_configs") / "default.yaml"


def recording(name: str) -> Path:
    """The folder of a bundled recording (one of `RECORDINGS`)."""
    if name not in RECORDINGS:
        raise ValueError(f"no bundled recording {name!r}; there are {', '.join(RECORDINGS)}")
    return _folder("legcap.recordings") / name


#: The folder `legcap demo` replays (simulated pedalling with reference truth).
DEMO_SESSION = recording(DEMO_RECORDING)
