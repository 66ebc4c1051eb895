"""The one YAML reader for configuration and session files: bounded, plain data only.

A YAML file from outside is read as hostile input:
- at most `MAX_BYTES` bytes, refused before parsing; only a regular file is opened (a FIFO or a
  device would block or never end);
- anchors and aliases (`&a`, `*a`, and so the merge key `<<: *a`) are refused at the first event
  that carries one, before anything is expanded: a few hundred bytes of nested aliases otherwise
  stand for billions of values;
- nesting deeper than `MAX_DEPTH` and more than `MAX_NODES` values are refused while composing;
- numbers as people write them are numbers (YAML 1.2: `1e-6`, `1e3`, `-2E-3`, `+1e6`, as well as
  YAML 1.1's `.5`, `5.`, `1.0e-6`); an integer of more than `MAX_INT_DIGITS` digits is refused.

Every refusal is one `UserError` naming the file and, where there is one, the line.
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import IO, Any

import yaml

from legcap.errors import UserError
from legcap.escaping import terminal

#: Largest YAML file read (bytes); legcap's own files are a few kB.
MAX_BYTES = 1 << 20
#: Deepest nesting of lists and mappings (legcap's files nest four levels).
MAX_DEPTH = 32
#: Most values (scalars, lists, mappings) in one file.
MAX_NODES = 100_000
#: Longest integer (digits) read; anything longer is no value legcap uses, and Python refuses to
#: convert more than 4300 digits.
MAX_INT_DIGITS = 100

#: YAML 1.2's floats with an exponent (`1e-6`, `1E3`, `+1e6`, `.5e3`); YAML 1.1's resolver wants
#: a dot and a signed exponent, so without this `1e-6` is a string.
_FLOAT_WITH_EXPONENT = re.compile(
    r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$"
)


class _Refused(yaml.YAMLError):
    """A file the reader does not accept; `line` is 1-based."""

    def __init__(self, line: int, message: str) -> None:
        super().__init__(message)
        self.line, self.message = line, message


if yaml.__with_libyaml__:  # libyaml's parser: the events ~6× faster than PyYAML's own
    from yaml._yaml import CParser as _Parser
else:  # pragma: no cover - PyYAML's wheels ship libyaml

    class _Parser(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser):  # type: ignore[no-redef]
        def __init__(self, stream: str) -> None:
            yaml.reader.Reader.__init__(self, stream)
            yaml.scanner.Scanner.__init__(self)
            yaml.parser.Parser.__init__(self)


class BoundedLoader(
    yaml.composer.Composer, _Parser, yaml.constructor.SafeConstructor, yaml.resolver.Resolver
):
    """A safe loader without anchors and aliases, with bounded depth and size, and YAML-1.2
    floats. The events come from a parser; composing them into nodes is PyYAML's Python
    composer (`compose_node` below), so every value passes the checks before it exists.

    `nodes` counts the values composed so far (`MAX_NODES` bounds it)."""

    def __init__(self, stream: str) -> None:
        _Parser.__init__(self, stream)
        yaml.composer.Composer.__init__(self)
        yaml.constructor.SafeConstructor.__init__(self)
        yaml.resolver.Resolver.__init__(self)
        self.nodes = 0
        self._depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        event = self.peek_event()
        mark = getattr(event, "start_mark", None)
        line = 0 if mark is None else mark.line + 1
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise _Refused(line, "YAML anchors and aliases (&, *) are not accepted")
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise _Refused(line, f"more than {MAX_NODES} values")
        if self._depth >= MAX_DEPTH:
            raise _Refused(line, f"nested deeper than {MAX_DEPTH} levels")
        self._depth += 1
        try:
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        return node

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        digits = sum(c.isalnum() for c in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise _Refused(
                node.start_mark.line + 1,
                f"an integer of {digits} digits (at most {MAX_INT_DIGITS} are accepted)",
            )
        value: int = super().construct_yaml_int(node)
        return value


_FLOAT_FIRST = list("-+0123456789.")
BoundedLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_WITH_EXPONENT, _FLOAT_FIRST)
# (a table of its own: add_constructor's types admit PyYAML's own loaders only)
BoundedLoader.yaml_constructors = {
    **yaml.constructor.SafeConstructor.yaml_constructors,
    "tag:yaml.org,2002:int": BoundedLoader.construct_yaml_int,
}


class Dumper(yaml.SafeDumper):
    """PyYAML's safe dumper that quotes text the reader would take for a number (`"2e3"`) and
    writes an object met twice in full each time: the reader refuses anchors and aliases, and
    PyYAML would otherwise write one for a list shared by two keys."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


Dumper.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_WITH_EXPONENT, _FLOAT_FIRST)


def dump_yaml(data: Any, stream: IO[str]) -> None:
    """Write `data` as legcap writes its YAML files (key order kept, short lists inline), so
    that `read_yaml` reads back the same values."""
    yaml.dump(
        data, stream, Dumper=Dumper, sort_keys=False, default_flow_style=None, allow_unicode=True
    )


def read_bytes_bounded(path: Path, limit: int, what: str = "file") -> bytes:
    """The bytes of a regular file of at most `limit` bytes; anything else is a `UserError`.

    The file is opened without blocking (a FIFO), checked to be a regular file (a device such as
    /dev/zero never ends) and read no further than the limit even if it grows meanwhile."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror or exc})") from None
    too_big = f"{path}: larger than {limit} bytes; refused (expected a {what})"
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UserError(f"{path}: not a regular file (expected a {what})")
        if info.st_size > limit:
            raise UserError(too_big)
        chunks: list[bytes] = []
        size = 0
        while size <= limit and (chunk := os.read(fd, limit + 1 - size)):
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if len(data) > limit:  # it grew since fstat
        raise UserError(too_big)
    return data


def load_yaml(text: str) -> Any:
    """Parse one YAML document with `BoundedLoader`. Raises `yaml.YAMLError` (`_Refused`
    included)."""
    loader = BoundedLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def _message(exc: yaml.YAMLError) -> tuple[int | None, str]:
    if isinstance(exc, _Refused):
        return exc.line, exc.message
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    text = terminal(problem)
    text = text if len(text) <= 100 else text[:99] + "…"
    return (None if mark is None else mark.line + 1), f"not valid YAML ({text})"


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML file's top-level mapping (empty for an empty file), read with `BoundedLoader`."""
    raw = read_bytes_bounded(path, MAX_BYTES, "YAML file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: cannot read (not UTF-8 text at byte {exc.start})") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        line, message = _message(exc)
        where = "" if line is None else f" line {line}:"
        raise UserError(f"{path}:{where} {message}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{path}: expected a mapping of keys at the top level")
    return data
