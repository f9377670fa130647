"""Characters refused in names (of systems, buses, lines, inverters; ``import --name``).

Control characters (Unicode category Cc: tab, newline, NUL, DEL; and the line and paragraph
separators Zl, Zp) would break a message, a CSV row, a log line or a TOML comment. Format
characters (Cf: the bidirectional overrides and isolates such as U+202E, zero-width spaces and
joiners, U+FEFF) are invisible and would let two names that look alike differ, or a report
show text in another order than it holds.
"""

from __future__ import annotations

import unicodedata

#: Categories of the control characters, and of the invisible format characters.
CONTROL_CATEGORIES = frozenset({"Cc", "Zl", "Zp"})
FORMAT_CATEGORIES = frozenset({"Cf"})


def bad_character(text: str) -> tuple[str, str] | None:
    """The first refused character of `text` as ``(escape, rule)``: its escape like
    ``'\\x00'`` or ``'\\u202e'`` and the rule it breaks; None when it has none."""
    for ch in text:
        cat = unicodedata.category(ch)
        if cat in CONTROL_CATEGORIES:
            return repr(ch), "must not contain control characters"
        if cat in FORMAT_CATEGORIES:
            return (
                ascii(ch),
                "must not contain invisible or bidirectional formatting characters",
            )
    return None


def one_line(text: str) -> str:
    """`text` as one printable line: every character that is not printable (a newline of a
    file name, a control or format character) written as its escape, e.g. ``\\n``."""
    return "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)
