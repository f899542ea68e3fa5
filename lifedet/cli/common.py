"""Argument helpers shared by the sub-commands: flag types that validate once, here, and the
mission options every planning command takes.

Every flag is checked by its argparse `type` (or right after parsing when it depends on another
flag), so a bad value exits 2 with a message naming the flag before any work starts; the
library below never names a flag.
"""
from __future__ import annotations

import argparse
import math
import os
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
    tag(p.add_argument("--mission", metavar="FILE", default=None,
                       help=help or "mission TOML file or shipped name (default: the Orbilander mission)"),
        MISSION_INPUT)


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


# ---------------------------------------------------------------------------------------------
# paths a command reads and writes: outputs never replace inputs, unusable outputs exit 2 early

INPUT, MISSION_INPUT, OUTPUT, OUTPUT_DIR = "input", "mission", "output", "output-dir"
MAX_FOLDER_FILES = 10_000  # an input folder's files compared with the outputs (specs, studies)


def tag(action: argparse.Action, role: str) -> argparse.Action:
    """Mark a parsed argument as a path the command reads (`INPUT`; `MISSION_INPUT`: a file or a
    shipped mission name) or writes (`OUTPUT`; `OUTPUT_DIR`: a folder it writes files into).
    `lifedet.cli` checks every tagged path after parsing, before the command runs."""
    action.lifedet_path = role  # type: ignore[attr-defined]
    return action


def input_arg(p: argparse.ArgumentParser, *flags: str, **kw) -> argparse.Action:
    return tag(p.add_argument(*flags, **kw), INPUT)


def output_arg(p: argparse.ArgumentParser, *flags: str, **kw) -> argparse.Action:
    return tag(p.add_argument(*flags, **kw), OUTPUT)


def label(action: argparse.Action) -> str:
    """How a message names an argument: its flags (`-o/--output`) or its metavar (`POLICY`)."""
    if action.option_strings:
        return "/".join(action.option_strings)
    return str(action.metavar) if action.metavar else str(action.dest).upper()


def tagged_paths(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[dict, dict, dict]:
    """(outputs, output folders, inputs) given on the command line: label -> path."""
    outs: dict[str, str] = {}
    dirs: dict[str, str] = {}
    ins: dict[str, str] = {}
    for a in parser._actions:
        role = getattr(a, "lifedet_path", None)
        v = getattr(args, a.dest, None)
        if role is None or v is None or not isinstance(v, (str, os.PathLike)):
            continue
        if role == OUTPUT:
            outs[label(a)] = os.fspath(v)
        elif role == OUTPUT_DIR:
            dirs[label(a)] = os.fspath(v)
        elif role == MISSION_INPUT:
            ins[label(a)] = _mission_file(os.fspath(v))
        else:
            ins[label(a)] = os.fspath(v)
    return outs, dirs, ins


def _mission_file(v: str) -> str:
    """The file a --mission value names (a shipped name resolves to the packaged file)."""
    if os.path.exists(v):
        return v
    from lifedet import mission as M

    return str(M.mission_path(v)) if v in M.shipped_missions() else v


def expand_inputs(inputs: dict[str, str]) -> dict[str, str]:
    """Inputs with every folder's files added (`SPECS (safety.toml)`, ...), so that an output
    aimed at a file of an input folder — or at a hard link to one — is refused too. At most
    MAX_FOLDER_FILES per folder (`guard_paths` refuses any existing file inside an input folder
    besides); symlinked folders are not followed."""
    out: dict[str, str] = {}
    for flag, path in inputs.items():
        out[flag] = path
        if not os.path.isdir(path):
            continue
        files = (os.path.join(root, f) for root, _, names in os.walk(path) for f in sorted(names))
        for n, full in enumerate(files):
            if n >= MAX_FOLDER_FILES:
                break
            out[f"{flag} ({os.path.relpath(full, path)})"] = full
    return out


def _inside_input_folder(outputs: dict[str, str], inputs: dict[str, str]) -> None:
    """An existing file inside an input folder is an input, however many files the folder has."""
    for fo, po in outputs.items():
        if not os.path.isfile(po):
            continue
        real = os.path.realpath(po)
        for fi, d in inputs.items():
            if os.path.isdir(d) and real.startswith(os.path.realpath(d).rstrip(os.sep) + os.sep):
                raise InputError(f"{fo} {po} is the same file as one in {fi} {d}: an output never "
                                 f"replaces an input; choose another {fo}")


def guard_paths(outputs: dict[str, str], folders: dict[str, str], inputs: dict[str, str]) -> None:
    """After parsing, before any work: refuse an output that is the same file as an input (or as
    another output), then an output that evidently cannot be written. An `InputError` (exit 2)
    naming the flags and the path."""
    from lifedet.fileio import OutputFileError, check_output_folder, check_output_path, refuse_overwrite

    refuse_overwrite({**outputs, **folders}, expand_inputs(inputs))
    _inside_input_folder(outputs, inputs)
    for flag, path in folders.items():
        try:
            if os.path.exists(path) and not os.path.isdir(path):
                raise OutputFileError(path, "is a file, expected a folder to write into")
            check_output_folder(path)
        except OutputFileError as e:
            raise InputError(f"{flag} {e}") from None
    for flag, path in outputs.items():
        try:
            check_output_path(path)
        except OutputFileError as e:
            raise InputError(f"{flag} {e}") from None


def flag_of_path(parser: argparse.ArgumentParser, args: argparse.Namespace, path: str,
                 derived: dict[str, str] | None = None) -> str | None:
    """The flag whose value names `path` (or a folder holding it): what an error while writing
    `path` must name. Derived outputs (a command's default output, files in an output folder)
    are looked up in `derived` first."""
    target = os.path.abspath(path)
    for flag, p in (derived or {}).items():
        if os.path.abspath(p) == target:
            return flag.split(" (")[0]
    best = None
    for a in parser._actions:
        v = getattr(args, a.dest, None)
        if not isinstance(v, (str, os.PathLike)):
            continue
        p = os.path.abspath(os.fspath(v))
        if p == target:
            return label(a)
        if target.startswith(p.rstrip(os.sep) + os.sep):
            best = best or label(a)
    return best
