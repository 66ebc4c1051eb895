"""Text from outside (a session, a file or folder name, a browser) made safe where it is shown.

Every string that legcap did not write itself — a session's folder name, its subject, notes and
markers, a calibration's fields, a DOT's device tag, a value quoted in an error message — goes
through one of these before it reaches a screen:

- `html` for the report and any HTML the dashboard builds;
- `markdown` for viser's markdown panels, which render raw HTML and markdown syntax;
- `terminal` for terminal lines and tables (no control characters, so no ANSI escapes);
- `excerpt` for a value quoted in an error message: short, printable, never expanded.
"""

from __future__ import annotations

import html as _html
import re

#: Characters quoted from a value in an error message, at most.
EXCERPT_CHARS = 80

#: Backslash-escaped in markdown: everything CommonMark gives a meaning (emphasis, links, code,
#: headings, lists, tables, HTML).
_MARKDOWN_SPECIAL = re.compile(r"([\\`*_{}\[\]()#+\-.!|~>])")
#: C0 and C1 control characters and DEL: a terminal obeys them (colours, cursor moves, titles).
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
#: The same but tabs and line breaks, which HTML shows as white space.
_CONTROL_BUT_SPACE = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]")


def html(text: object) -> str:
    """`text` as HTML character data or an attribute value (quotes escaped too; control
    characters shown as `\\xNN`, as on the terminal)."""
    return _html.escape(_shown(_CONTROL_BUT_SPACE, text), quote=True)


def markdown(text: object) -> str:
    """`text` shown literally by a markdown renderer that also renders raw HTML (viser's).

    `&`, `<` and `>` are escaped as entities (the renderer shows `<` for `&lt;`; without `<` no
    tag can start, so quotes stay as they are: their entities hold a `#`, which the markdown
    step would break into visible text), markdown syntax is backslash-escaped, and line breaks
    become spaces so that a value cannot start a new block.
    """
    flat = " ".join(terminal(text).split())
    return _MARKDOWN_SPECIAL.sub(r"\\\1", _html.escape(flat, quote=False))


def terminal(text: object) -> str:
    """`text` with every control character shown as `\\xNN`, so printing it cannot steer the
    terminal."""
    return _shown(_CONTROL, text)


def _shown(control: re.Pattern[str], text: object) -> str:
    """`text` with each character `control` matches written as `\\xNN`."""
    return control.sub(lambda m: f"\\x{ord(m.group()):02x}", str(text))


def excerpt(value: object, limit: int = EXCERPT_CHARS) -> str:
    """A short printable quotation of `value` for an error message (at most `limit` characters).

    Containers are not expanded (a YAML alias bomb is small as text and huge once printed):
    a list or mapping is described by its type and length; a long string or number is cut.
    """
    if isinstance(value, dict | list | tuple | set):
        return f"a {type(value).__name__} of {len(value)} items"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    text = repr(value) if isinstance(value, str) else str(value)
    text = terminal(text)
    return text if len(text) <= limit else text[: limit - 1] + "…"
