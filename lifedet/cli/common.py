"""Argument helpers shared by the sub-commands: flag types that validate once, here, and the
mission options every planning command takes.

Every flag is checked by its argparse `type` (or right after parsing when it depends on another
flag), so a bad value exits 2 with a message naming the flag before any work starts; the
library below never names a flag.
"""
from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from lifedet.errors import InputError


def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got '{text}'") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got '{text}'")
    return v


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got '{text}'") from None


def positive_int(text: str) -> int:
    v = _integer(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def nonnegative_int(text: str) -> int:
    v = _integer(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {v}")
    return v


def positive_float(text: str) -> float:
    v = _number(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v:g}")
    return v


def probability(text: str) -> float:
    v = _number(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], got {v:g}")
    return v


def capacity_fraction(text: str) -> float:
    """An accumulation rate: a fraction of the chamber capacity in (0, 1]."""
    v = _number(text)
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction of capacity in (0, 1], got {v:g}")
    return v


def npz_path(text: str) -> str:
    if not text.endswith(".npz"):
        raise argparse.ArgumentTypeError(f"policy files must end in .npz, got '{text}'")
    return text


def add_mission(p: argparse.ArgumentParser, help: str | None = None) -> None:
    p.add_argument("--mission", metavar="FILE", default=None,
                   help=help or "mission TOML file or shipped name (default: the Orbilander mission)")


def add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lambda", dest="lam", type=probability, default=None, metavar="L",
                   help="weight of a wrong declaration vs running cost, in [0, 1] (default: mission)")
    p.add_argument("--accumulation-rate", type=capacity_fraction, default=None, metavar="R",
                   help="mean accumulation per step as a fraction of capacity (default: mission)")


def load_mission_with_overrides(args: argparse.Namespace):
    """The effective mission: the file plus --lambda / --accumulation-rate written into it."""
    from lifedet import mission as M

    mission = M.load(args.mission)
    lam = getattr(args, "lam", None)
    rate = getattr(args, "accumulation_rate", None)
    if lam is not None or rate is not None:
        mission = mission.with_overrides(lam=lam, accumulation_rate=rate)
    return mission


def flagged(flag: str, load: Callable, *a, **kw):
    """`load(*a)`, with an input error prefixed by the flag that named the file."""
    try:
        return load(*a, **kw)
    except InputError as e:
        raise InputError(f"{flag}: {e}") from None
