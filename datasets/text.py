"""Text read from a file, made safe to show on a terminal."""

from __future__ import annotations

import re

# C0 controls (ESC, BEL, CR, newline, ...), DEL, C1 controls (CSI 0x9b, OSC 0x9d, ...), and
# the invisible Unicode marks that reorder or hide text (bidi overrides and isolates,
# zero-width characters, the byte-order mark)
CONTROLS = re.compile("[\x00-\x1f\x7f-\x9f\u200b-\u200f\u202a-\u202e\u2060-\u2069\ufeff]")


def escape_controls(text: str) -> str:
    """`text` with every control character written as a Python escape (`\\x1b`, `\\u202e`), so
    that a string from a file cannot move the cursor, retitle or clear the terminal."""
    return CONTROLS.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)
