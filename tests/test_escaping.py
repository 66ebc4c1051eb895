"""Text from outside is shown literally: HTML, markdown, terminal, error-message excerpts."""

from __future__ import annotations

from legcap import escaping

PAYLOAD = 'x<iframe srcdoc="<script>alert(1)</script>"> **bold** [link](javascript:1)\x1b[31m'


def test_html_escapes_tags_and_quotes() -> None:
    out = escaping.html(PAYLOAD)
    assert "<" not in out and '"' not in out
    assert "&lt;iframe srcdoc=&quot;" in out


def test_html_shows_control_characters_instead_of_carrying_them():
    """Regression: a folder named with an ANSI escape put raw ESC bytes into the report."""
    assert escaping.html("e\x1b[31mred") == "e\\x1b[31mred"
    assert escaping.html("two\nlines\tand a tab") == "two\nlines\tand a tab"


def test_markdown_leaves_no_tag_no_markup_and_no_new_block() -> None:
    out = escaping.markdown(PAYLOAD + "\n# heading")
    assert "<" not in out and "\n" not in out
    assert r"\*\*bold\*\*" in out and r"\[link\]\(javascript:1\)" in out
    assert r"\# heading" in out
    assert "\x1b" not in out


def test_markdown_keeps_quotes_and_ampersands_readable() -> None:
    # an entity such as &#x27; would become "&\\#x27;" (shown as written) after the markdown step
    assert escaping.markdown('it\'s "q" & <b>') == 'it\'s "q" &amp; &lt;b&gt;'


def test_terminal_shows_control_characters_instead_of_obeying_them() -> None:
    assert escaping.terminal("a\x1b[2Jb\x07") == "a\\x1b[2Jb\\x07"
    assert escaping.terminal("Grüße") == "Grüße"


def test_excerpt_is_short_and_never_expands_containers() -> None:
    assert escaping.excerpt("y" * 1000).endswith("…")
    assert len(escaping.excerpt("y" * 1000)) == escaping.EXCERPT_CHARS
    nested: list[object] = [[1] * 10] * 10
    assert escaping.excerpt(nested) == "a list of 10 items"
    assert "digits" in escaping.excerpt(10**5000)
    assert escaping.excerpt("1e-6") == "'1e-6'"
    assert escaping.excerpt(0.5) == "0.5"
