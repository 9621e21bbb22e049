"""Text from outside (an operator's mission, a model's words, a log line) made safe to use and to show.

Two uses of one rule set. `mission_text` normalises a mission where it enters the system (the
CLI, the cerebellum, the planner's prompt): Unicode NFC, control and format characters (ESC, BEL,
bidi overrides and isolates, zero-width marks) removed, line breaks and tabs folded into single
spaces, the length bounded; the result is one line that no prompt can read as a new section.
`printable` is for a terminal, a log file or a report: the same unsafe characters are shown as
escapes (`\\x1b`, `\\u202e`), so nothing is hidden and nothing reaches a terminal raw.
`quoted` puts text into a prompt as data: a JSON string literal on one line.
"""

from __future__ import annotations

import json
import re
import unicodedata

MISSION_MAX_CHARS = 2000  # a mission is a few sentences; this bounds the prompt and the link message
_WHITESPACE = re.compile(r"\s+")
# Terminal escape sequences (CSI "ESC [ ... final", OSC "ESC ] ... BEL|ST", two-byte ESC x): removed
# whole, so no "[2J" is left behind when the ESC itself is dropped.
_ANSI = re.compile(
    r"\x1b\[[0-?]*[ -/]*[@-~]|\x9b[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)?|\x1b[@-Z\\-_]"
)


def is_unsafe(ch: str) -> bool:
    """Control (Cc), format (Cf: bidi controls, zero-width marks), line/paragraph separators, surrogates."""
    return unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp", "Cs")


def clip(text: str, max_chars: int) -> str:
    """At most `max_chars` characters, an ellipsis marking a cut."""
    return text if len(text) <= max_chars else text[: max(0, max_chars - 1)] + "…"


def one_line(text: str, max_chars: int = MISSION_MAX_CHARS) -> str:
    """NFC; whitespace runs (newlines, tabs, separators) become one space; other unsafe characters
    are dropped; stripped; at most `max_chars` characters. Idempotent."""
    text = _ANSI.sub("", unicodedata.normalize("NFC", str(text)))
    text = "".join(" " if ch.isspace() or ch in "\u2028\u2029" else ch for ch in text)
    text = "".join(ch for ch in text if not is_unsafe(ch))
    return clip(_WHITESPACE.sub(" ", text).strip(), max_chars)


def mission_text(text: str) -> str:
    """A mission as the system uses it: one safe line of at most MISSION_MAX_CHARS ('' if nothing is left)."""
    return one_line(text, MISSION_MAX_CHARS)


def printable(text: str, keep_newlines: bool = False) -> str:
    """Text for a terminal, a log or a report title: unsafe characters written as escapes."""
    out: list[str] = []
    for ch in str(text):
        if not is_unsafe(ch) or ch == "\t" or (ch == "\n" and keep_newlines):
            out.append(ch)
        else:
            n = ord(ch)
            out.append(f"\\x{n:02x}" if n < 0x100 else f"\\u{n:04x}" if n < 0x10000 else f"\\U{n:08x}")
    return "".join(out)


def quoted(text: str) -> str:
    """Text as prompt data: a JSON string literal on one line (quotes, backslashes, controls escaped)."""
    out: list[str] = []
    for ch in json.dumps(str(text), ensure_ascii=False):
        if is_unsafe(ch):  # json leaves bidi controls and U+2028 raw; escape them too (still valid JSON)
            n = ord(ch)
            if n > 0xFFFF:  # as JSON writes it: a surrogate pair
                n -= 0x10000
                out.append(f"\\u{0xD800 + (n >> 10):04x}\\u{0xDC00 + (n & 0x3FF):04x}")
            else:
                out.append(f"\\u{n:04x}")
        else:
            out.append(ch)
    return "".join(out)


def unquoted(value: str) -> str:
    """The inverse of `quoted` for a prompt reader; a value that is not a JSON string is returned as it is."""
    value = value.strip()
    if len(value) >= 2 and value[0] == '"' and value[-1] == '"':
        try:
            out = json.loads(value)
        except ValueError:
            return value
        if isinstance(out, str):
            return out
    return value
