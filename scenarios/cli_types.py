"""argparse value types shared by every layer's subcommands (argparse names the flag in its one-line error)."""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from scenarios.errors import UserError


def whole_number_at_least(low: int, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    return whole_number_at_least(1, text)


def non_negative_int(text: str) -> int:
    return whole_number_at_least(0, text)


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_float(text: str) -> float:
    value = _number(text)
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def probability(text: str) -> float:
    """A probability strictly between 0 and 1."""
    value = _number(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return value


def rate(text: str) -> float:
    """A probability that may be 0 but not 1 (a deviation rate: how often something happens)."""
    value = _number(text)
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1), got {text}")
    return value


def output_dir(flag: str, path) -> Path:
    """`path` as a directory the command can write into, created when missing; one line naming
    `flag` when it cannot be created or written."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{flag} {out}: cannot create ({exc.strerror})") from None
    if not os.access(out, os.W_OK):
        raise UserError(f"{flag} {out}: not writable")
    return out


def output_file(flag: str, path) -> Path:
    """`path` as a file the command can write: in an existing, writable directory, not a directory itself."""
    out = Path(path)
    if not out.parent.is_dir():
        raise UserError(f"{flag} {out}: directory {out.parent} does not exist")
    if out.is_dir():
        raise UserError(f"{flag} {out}: is a directory")
    if not os.access(out.parent, os.W_OK):
        raise UserError(f"{flag} {out}: directory {out.parent} is not writable")
    return out
