"""Writing a file a command was asked for (a report, an export, session.yaml's update): checked
first, then written to a temporary file beside the target and renamed over it, so a failure never
leaves a half-written target; an operating-system failure becomes one `UserError` line naming the
path and the reason.

What is refused, `force` included: a target that is not a regular file (a folder, a device, a
FIFO, a symlink), a target whose parent is not a folder, and any path that is the same file as one
of `keep` (the files a session itself uses), however it is spelled (`S/./pelvis.csv`, a path
through a symlink, a hard link).
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path

from legcap.errors import UserError


def reason(exc: BaseException) -> str:
    """The operating system's words for `exc` ("No space left on device"), else its text."""
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


@contextlib.contextmanager
def reported(path: Path, doing: str = "cannot write") -> Iterator[None]:
    """An `OSError` inside the block becomes one line naming `path` (not the temporary name the
    error may carry) and the reason."""
    try:
        yield
    except OSError as exc:
        raise UserError(f"{path}: {doing} ({reason(exc)})") from None


def same_file(a: Path, b: Path) -> bool:
    """`a` and `b` name one file: equal once resolved, or (both existing) the same inode."""
    try:
        if a.resolve() == b.resolve():
            return True
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except (OSError, RuntimeError):  # a symlink loop names nothing we could keep
        return False


def check_target(path: Path, *, force: bool, keep: Iterable[tuple[Path, str]] = ()) -> Path:
    """Refuse `path` as a target (see the module docstring); `keep` holds (path, what it is)."""
    path = Path(path)
    for kept, what in keep:
        if same_file(path, kept):
            raise UserError(f"{path}: is {what}; it is never replaced (choose another file)")
    with reported(path, "cannot be a target"):  # a name too long, a folder we may not enter
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise UserError(f"{path}: not a regular file; choose a file name for --out")
        if path.exists() and not force:
            raise UserError(f"{path}: already exists; choose another --out or add --force")
        return check_parent(path)


def check_parent(path: Path) -> Path:
    """Refuse `path` when the nearest existing folder above it is not a folder (a file, a device):
    nothing could be created there."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UserError(f"{parent}: not a folder, so {path} cannot be created there")
    return path


def write_text(
    path: Path, text: str, *, force: bool = False, keep: Iterable[tuple[Path, str]] = ()
) -> Path:
    """Write `text` (UTF-8, `\\n` line ends) to `path` after `check_target`, atomically; missing
    parent folders are created. Returns `path`."""
    return write_chunks(path, (text,), force=force, keep=keep)


def write_chunks(
    path: Path, chunks: Iterable[str], *, force: bool = False, keep: Iterable[tuple[Path, str]] = ()
) -> Path:
    """`write_text` of the concatenated `chunks`, taken one at a time, so a long export is never
    whole in memory. An error while the chunks are made (a `UserError` too) removes the temporary
    file and leaves the target as it was."""
    path = check_target(path, force=force, keep=keep)
    with reported(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        # A fresh name opened exclusively: nothing placed at a guessable name is followed.
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        try:
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                for chunk in chunks:
                    fh.write(chunk)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    return path
