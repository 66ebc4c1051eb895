"""The data folder: where legcap writes what a clinician makes by default, never the working
directory (a git checkout, where patient data could be committed).

    <data folder>/sessions/<name>/   recordings started from the dashboard, and `--record NAME`
    <data folder>/configs/<name>.yaml   the dashboard's "Save current values"

The folder is `--data-dir DIR`, else the configuration's `data_dir`, else `~/legcap` (`~` is
$HOME). It is created on first need, readable by its owner only (mode 0700); one that already
exists with looser permissions is used, with a warning. A name typed in the browser must be a
bare file name (`bare_name`): a name is never a way out of the folder.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from legcap.errors import UserError
from legcap.escaping import excerpt

DEFAULT_DATA_DIR = "~/legcap"

#: The longest name accepted for a session or a saved configuration (characters).
MAX_NAME_CHARS = 100


def bare_name(text: object, what: str) -> str | None:
    """`text` as a file name inside one folder, or None when it is empty (the caller picks a
    time stamp); anything that could name another place or hide is refused (UserError)."""
    if text is None:
        return None
    if not isinstance(text, str):
        raise UserError(f"{what}: expected a name, got {excerpt(text)}")
    name = text.strip()
    if not name:
        return None
    why = None
    if len(name) > MAX_NAME_CHARS:
        why = f"at most {MAX_NAME_CHARS} characters (got {len(name)})"
    elif "/" in name or "\\" in name:
        why = "a bare name, without / or \\"
    elif ".." in name:
        why = "a name without '..'"
    elif name.startswith("."):
        why = "a name that does not start with '.' (no hidden files)"
    elif not name.isprintable():
        why = "a name without control characters"
    if why is not None:
        raise UserError(f"{what}: expected {why}, got {excerpt(name)}")
    return name


def time_stamp(prefix: str) -> str:
    """A default name: `prefix-YYYYmmdd-HHMMSS` in local time (what the clinician's clock says)."""
    return datetime.now().strftime(f"{prefix}-%Y%m%d-%H%M%S")


@dataclass(frozen=True)
class DataFolder:
    """One data folder (`root`, absolute or relative to the working directory)."""

    root: Path

    @classmethod
    def choose(cls, option: str | None = None, configured: str | None = None) -> DataFolder:
        """--data-dir wins over the configuration's `data_dir`, which wins over ~/legcap."""
        return cls(Path(option or configured or DEFAULT_DATA_DIR).expanduser())

    @property
    def sessions(self) -> Path:
        return self.root / "sessions"

    @property
    def configs(self) -> Path:
        return self.root / "configs"

    def looseness(self) -> str | None:
        """Why the existing folder is readable by others (a warning), or None."""
        try:
            mode = self.root.stat().st_mode
        except OSError:
            return None
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            return (
                f"data folder {self.root} is accessible to other users (mode "
                f"{stat.S_IMODE(mode):o}); `chmod 700 {self.root}` keeps patient data private"
            )
        return None

    def ensure(self, sub: Path, warn: Callable[[str], None] | None = None) -> Path:
        """Create the data folder (mode 0700) and its sub-folder `sub` when missing."""
        existed = self.root.is_dir()
        try:
            for folder in (self.root, sub):
                folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(
                f"data folder {self.root}: cannot create {sub} ({exc.strerror or exc}); "
                "choose another with --data-dir"
            ) from None
        if not existed:
            os.chmod(self.root, 0o700)  # whatever the umask or parents=True made of it
        elif warn is not None and (loose := self.looseness()):
            warn(loose)
        return sub

    def session(self, name: object, warn: Callable[[str], None] | None = None) -> Path:
        """The new session folder `sessions/<name>` (a time stamp when `name` is empty)."""
        checked = bare_name(name, "session name") or time_stamp("session")
        return self.ensure(self.sessions, warn) / checked

    def config_file(self, name: object, warn: Callable[[str], None] | None = None) -> Path:
        """The new configuration file `configs/<name>.yaml` (a time stamp when empty)."""
        checked = bare_name(name, "save") or time_stamp("config")
        if not checked.endswith((".yaml", ".yml")):
            checked += ".yaml"
        return self.ensure(self.configs, warn) / checked

    def record_target(self, text: str, warn: Callable[[str], None] | None = None) -> Path:
        """`--record TEXT`: a path when it contains a slash (relative to the working directory),
        else a session name in the data folder."""
        if "/" in text:
            return Path(text)
        return self.session(bare_name(text, "--record") or time_stamp("session"), warn)
