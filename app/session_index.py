"""The session index: `<data folder>/index.sqlite`, one row per folder under `<data folder>/sessions`
with that folder's signature and summary (legcap.session_summary), so that listing 200 sessions
costs a few stats per folder, not 200 runs of the data path.

The folders stay the source of truth; the index is a cache that can always be rebuilt from them:

- a folder's signature is the size and modification time (ns) of its session.yaml and its CSV
  files and the listing of the folder itself; `refresh()` stats every folder, summarises only those
  whose signature changed (or that are new) and drops the rows of folders that are gone;
- a broken folder is a row with state "broken", a folder being recorded one with "recording";
  neither is ever a reason for the list to fail;
- an index file that is not ours (an older schema, garbage, a corrupt database, a symlink) is
  removed and rebuilt; one locked by another process for longer than `TIMEOUT_S` is left alone
  and this index works in memory for the time being;
- the index stores names, never paths: each name read back must be a bare child of sessions/
  (so a hostile index file cannot point us outside the data folder), and every value is bound as
  an SQL parameter, never written into the statement;
- the file is created with mode 0600 inside the data folder (mode 0700, DataFolder.ensure).

Two processes (the dashboard and `legcap replay --record`) may use one index at once: each
write is one short transaction, and summaries are computed outside any transaction.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sqlite3
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

from legcap.datafolder import DataFolder
from legcap.errors import UserError
from legcap.session_summary import SessionEntry, summarise

__all__ = ["INDEX_NAME", "SCHEMA_VERSION", "SessionEntry", "SessionIndex", "folder_signature"]

log = logging.getLogger(__name__)
_T = TypeVar("_T")

INDEX_NAME = "index.sqlite"
#: Bumped whenever the table or the summary's meaning changes: an index of another version is
#: rebuilt (stored as SQLite's user_version).
SCHEMA_VERSION = 1
#: Seconds a process waits for another one's transaction before giving up.
TIMEOUT_S = 5.0

_TABLE = (
    "CREATE TABLE IF NOT EXISTS sessions ("
    " name TEXT PRIMARY KEY NOT NULL,"
    " signature TEXT NOT NULL,"
    " subject TEXT NOT NULL,"
    " started TEXT NOT NULL,"
    " entry TEXT NOT NULL)"
)


def _listed_name(name: object) -> bool:
    """Whether `name` can be a session folder's name directly under sessions/ (no way out)."""
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and not name.startswith(".")
        and "/" not in name
        and "\\" not in name
        and "\0" not in name
    )


def folder_signature(folder: Path) -> str:
    """Sizes and modification times (ns) of `folder` itself, its session.yaml and its CSV files,
    as text ("" when the folder cannot be listed: it is then summarised as broken)."""
    parts = []
    try:
        st = os.stat(folder, follow_symlinks=False)
        parts.append(f".:{st.st_mtime_ns}")
        with os.scandir(folder) as it:
            for e in it:
                if e.name == "session.yaml" or e.name.endswith(".csv"):
                    s = e.stat(follow_symlinks=False)
                    parts.append(f"{e.name}:{s.st_size}:{s.st_mtime_ns}")
    except OSError:
        return ""
    return json.dumps(sorted(parts))


class SessionIndex:
    """The index of the data folder `root` (the file `<root>/index.sqlite`)."""

    def __init__(self, root: Path) -> None:
        self.folder = DataFolder(Path(root))
        self.root = self.folder.root
        self.file = self.root / INDEX_NAME
        self._memory: sqlite3.Connection | None = None  # when the file cannot be used

    @property
    def sessions(self) -> Path:
        return self.folder.sessions

    # -- the file ------------------------------------------------------------------------------
    def _open_file(self) -> sqlite3.Connection:
        self.folder.ensure(self.root)
        try:
            st = os.lstat(self.file)
            if not stat.S_ISREG(st.st_mode):
                self._remove("not a regular file")
        except FileNotFoundError:
            pass
        fd = os.open(self.file, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)
        os.close(fd)
        os.chmod(self.file, 0o600)
        con = sqlite3.connect(self.file, timeout=TIMEOUT_S, isolation_level=None)
        try:
            self._check(con)
        except BaseException:
            con.close()
            raise
        return con

    def _check(self, con: sqlite3.Connection) -> None:
        """Our schema of our version, else (an empty, foreign or older file) made so."""
        (version,) = con.execute("PRAGMA user_version").fetchone()
        if version == SCHEMA_VERSION:
            con.execute("SELECT name, signature, subject, started, entry FROM sessions LIMIT 1")
            return
        with _transaction(con):
            con.execute("DROP TABLE IF EXISTS sessions")
            con.execute(_TABLE)
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION:d}")  # an int of ours

    def _remove(self, why: str) -> None:
        log.warning("session index %s: %s; rebuilding it from the session folders", self.file, why)
        for suffix in ("", "-journal", "-wal", "-shm"):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(f"{self.file}{suffix}")

    @contextlib.contextmanager
    def _connection(self) -> Iterator[sqlite3.Connection]:
        """The index's database: the file, rebuilt once when it is not a usable index; in
        memory when it cannot be (locked, read-only folder)."""
        if self._memory is not None:
            yield self._memory
            return
        con = None
        for attempt in range(2):
            try:
                con = self._open_file()
                break
            except sqlite3.OperationalError as exc:
                if "locked" in str(exc) or "busy" in str(exc):
                    break
                if attempt == 0:
                    self._remove(f"unusable ({exc})")
            except sqlite3.DatabaseError as exc:  # not a database, malformed
                if attempt == 0:
                    self._remove(f"unusable ({exc})")
            except (OSError, UserError) as exc:
                log.warning("session index %s: cannot be used (%s); kept in memory", self.file, exc)
                break
        if con is None:
            yield self._in_memory()
            return
        try:
            yield con
        finally:
            con.close()

    def _in_memory(self) -> sqlite3.Connection:
        """The index for this object's lifetime when the file cannot be used (rebuilt from the
        folders by the next refresh)."""
        if self._memory is None:
            self._memory = sqlite3.connect(
                ":memory:", isolation_level=None, check_same_thread=False
            )
            self._check(self._memory)
        return self._memory

    def _robust(self, use: Callable[[sqlite3.Connection], _T]) -> _T:
        """`use(connection)`; a file found corrupt or locked meanwhile is rebuilt once, or left
        for memory: the index never fails its caller."""
        for attempt in range(3):
            try:
                with self._connection() as con:
                    return use(con)
            except sqlite3.OperationalError as exc:
                if attempt == 2 or self._memory is not None:
                    raise
                log.warning("session index %s: %s; kept in memory", self.file, exc)
                self._in_memory()
            except sqlite3.DatabaseError as exc:
                if attempt == 2 or self._memory is not None:
                    raise
                self._remove(f"unusable ({exc})")
        raise AssertionError("unreachable")

    # -- the rows ------------------------------------------------------------------------------
    def _rows(self, con: sqlite3.Connection) -> dict[str, tuple[str, str]]:
        """name → (signature, entry JSON) of every row whose name is acceptable."""
        out = {}
        for name, signature, entry in con.execute("SELECT name, signature, entry FROM sessions"):
            if _listed_name(name) and isinstance(signature, str) and isinstance(entry, str):
                out[name] = (signature, entry)
        return out

    def _entry(self, name: str, text: str) -> SessionEntry | None:
        try:
            return SessionEntry.from_mapping(json.loads(text), self.sessions / name)
        except (ValueError, RecursionError):  # a row not written by us
            return None

    @staticmethod
    def _store(con: sqlite3.Connection, signature: str, entry: SessionEntry) -> None:
        with _transaction(con):
            con.execute(
                "INSERT OR REPLACE INTO sessions (name, signature, subject, started, entry) "
                "VALUES (?, ?, ?, ?, ?)",
                (
                    entry.name,
                    signature,
                    entry.subject,
                    entry.started,
                    json.dumps(entry.to_mapping()),
                ),
            )

    def _folders(self) -> list[str]:
        """The names under sessions/ that may be sessions (hidden ones are half-written)."""
        try:
            with os.scandir(self.sessions) as it:
                return sorted(e.name for e in it if _listed_name(e.name) and e.is_dir())
        except OSError:  # no sessions/ yet, or not readable: nothing to list
            return []

    def refresh(self, progress: Callable[[int, int], None] | None = None) -> list[SessionEntry]:
        """Recheck every folder's signature, summarise the changed and new ones, drop the gone
        ones; the entries, newest first. `progress(done, total)` after each summary."""
        names = self._folders()

        def run(con: sqlite3.Connection) -> None:
            rows = self._rows(con)
            gone = [(n,) for n in rows if n not in names]
            if gone:
                with _transaction(con):
                    con.executemany("DELETE FROM sessions WHERE name = ?", gone)
            changed = []
            for name in names:
                signature = folder_signature(self.sessions / name)
                row = rows.get(name)
                if row is None or row[0] != signature or self._entry(name, row[1]) is None:
                    changed.append((name, signature))
            for done, (name, signature) in enumerate(changed, start=1):
                self._store(con, signature, summarise(self.sessions / name))
                if progress is not None:
                    progress(done, len(changed))

        self._robust(run)
        return self.entries()

    def update(self, path: Path) -> SessionEntry:
        """Summarise the folder `path` (a child of sessions/) now, e.g. when a recording ended."""
        path = Path(path)
        if not _listed_name(path.name) or not _same_dir(path.parent, self.sessions):
            raise UserError(f"{path}: not a session folder of the data folder {self.root}")
        signature = folder_signature(path)
        entry = summarise(self.sessions / path.name)
        self._robust(lambda con: self._store(con, signature, entry))
        return entry

    def entries(self, subject: str | None = None) -> list[SessionEntry]:
        """The indexed sessions (of `subject` only, when given), newest first (by start, then by
        name; those without a start last)."""
        args: tuple[str, ...]
        query, args = "SELECT name, entry FROM sessions", ()
        if subject is not None:  # the subject is a bound parameter, never part of the statement
            query, args = query + " WHERE subject = ?", (subject,)
        rows = self._robust(lambda con: con.execute(query, args).fetchall())
        out = [
            e
            for name, text in rows
            if _listed_name(name) and isinstance(text, str)
            if (e := self._entry(name, text)) is not None
        ]
        out.sort(key=lambda e: (e.started, e.name), reverse=True)
        return out

    def subjects(self) -> list[str]:
        """Every subject with at least one indexed session, sorted."""
        query = "SELECT DISTINCT subject FROM sessions WHERE subject != ''"
        rows = self._robust(lambda con: con.execute(query).fetchall())
        return sorted(s for (s,) in rows if isinstance(s, str))


def _same_dir(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except (OSError, RuntimeError):
        return False


@contextlib.contextmanager
def _transaction(con: sqlite3.Connection) -> Iterator[None]:
    """One immediate transaction (the write lock taken at once, waited for up to the timeout)."""
    con.execute("BEGIN IMMEDIATE")
    try:
        yield
    except BaseException:
        con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")
