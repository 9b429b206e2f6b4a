"""Suggestions ("did you mean")  for names that were not found (nodes, meshes, clips, targets).

Matching is case-insensitive: an exact case-insensitive match comes first, then names that
contain the given text (or are contained in it), then the closest by
:func:`difflib.get_close_matches` (ratio >= 0.6) on lower-cased names. At most ``limit``
names are suggested, best first.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence


def close_names(ref: str, names: Sequence[str], limit: int = 3) -> list[str]:
    """Up to ``limit`` names from ``names`` that ``ref`` was probably meant to be."""
    wanted = str(ref).lower()
    lowered: dict[str, str] = {}
    for name in names:
        lowered.setdefault(name.lower(), name)
    if wanted in lowered:  # only the case differs: that is the one
        return [lowered[wanted]]
    out: list[str] = []
    if wanted:
        out += [
            n for low, n in lowered.items() if low != wanted and (wanted in low or low in wanted)
        ]
    out += [lowered[m] for m in difflib.get_close_matches(wanted, list(lowered), n=limit)]
    return list(dict.fromkeys(out))[:limit]


def did_you_mean(ref: object, names: Sequence[str]) -> str:
    """``"; did you mean 'Foo'?"`` (or ``'A' or 'B'``), or ``""`` when nothing is close."""
    if not isinstance(ref, str):
        return ""
    hits = close_names(ref, [n for n in names if n])
    if not hits:
        return ""
    return "; did you mean " + " or ".join(repr(h) for h in hits) + "?"


def plural(count: int, noun: str, many: str | None = None) -> str:
    """``1 example``, ``2 examples`` (``many``: the plural when it is not noun + s)."""
    return f"{count} {noun if count == 1 else (many or noun + 's')}"
