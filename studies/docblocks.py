"""Generated blocks inside hand-written docs: replace the text between two marker lines, keep the rest."""

from __future__ import annotations

import os


def splice(text: str, begin: str, end: str, replacement: str) -> str | None:
    """text with everything from `begin` through `end` replaced by `replacement`; None without the markers."""
    if begin not in text or end not in text:
        return None
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + replacement + tail


def write_block(path: str, begin: str, end: str, body: str) -> bool:
    """Put body between the markers of the file at path; False when the file or its markers are missing."""
    if not os.path.exists(path):
        return False
    with open(path) as f:
        new = splice(f.read(), begin, end, begin + "\n" + body + "\n" + end)
    if new is None:
        return False
    with open(path, "w") as f:
        f.write(new)
    return True
