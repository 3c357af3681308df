"""Input checks shared by the API and the panels: names, numbers, poses.

Names that become file or directory names (datasets, checkpoints, user objects) must
match ``[a-z0-9][a-z0-9_-]{0,63}`` in full (``re.fullmatch``: ``$`` would let a trailing
newline through, making ``"abc\n"`` a directory no request could name again), so no request
can escape the studio's data folder.
"""
from __future__ import annotations

import math
import re

from studio.errors import BadRequest

NAME_PATTERN = r"[a-z0-9][a-z0-9_-]{0,63}"
NAME_RE = re.compile(NAME_PATTERN)


def check_name(name, what: str = "name") -> str:
    """A safe file-system name or BadRequest (400) naming the rule."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        shown = name[:80] + "…" if isinstance(name, str) and len(name) > 80 else name
        raise BadRequest(f"{what} must match [a-z0-9][a-z0-9_-]{{0,63}} (no paths), got {shown!r}")
    return name


def finite(x, what: str, lo: float | None = None, hi: float | None = None) -> float:
    """A finite float within [lo, hi] or BadRequest."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise BadRequest(f"{what} must be a number, got {type(x).__name__}")
    try:
        v = float(x)
    except OverflowError:           # an int of hundreds of digits
        raise BadRequest(f"{what} is out of range") from None
    if not math.isfinite(v):
        raise BadRequest(f"{what} must be finite, got {x!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise BadRequest(f"{what} must be within [{lo}, {hi}], got {v}")
    return v
