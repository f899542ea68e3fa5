"""The `lifedet` command: one sub-command per user job, one module per sub-command.

Exit codes (`lifedet.errors.ExitCode`): 0 success (for `verify`: nothing critical or major
violated), 1 a blocking property violation (or an INCONCLUSIVE verdict under --strict), 2
unusable input (bad file, bad option, model mismatch), 3 internal error (a bug: one line asking
for a report; the traceback with --debug or LIFEDET_DEBUG=1), 130 interrupted. Input errors
print one message naming the file, field and expected form — never a traceback.

Paths: every argument a command reads or writes is tagged in its parser
(`lifedet.cli.common.tag`); right after parsing, before the command runs, an output that is the
same file as an input (symlinks and hard links included; a folder's files count) or that
evidently cannot be written is refused with exit 2 naming the flags. A module may add the paths
it derives (a default output, the files of an output folder) with `derived_paths(args)`. An
output that fails while written (`lifedet.fileio.OutputFileError`) also exits 2, naming the flag.

Heavy imports (numpy, scipy, pgmpy, z3, matplotlib) happen inside the commands, so that
`lifedet --help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from lifedet.errors import ExitCode, FingerprintMismatch, InputError
from lifedet.fileio import OutputFileError

# A sub-command is a module of this package with `NAME`, `ORDER` (its place in `--help`) and
# `register(subparsers)`; adding a command is adding a module.
HELPERS = ("common", "specsearch", "__main__")

EPILOG = """exit codes:
  0    success (verify: nothing critical or major violated)
  1    a critical or major property violated (or INCONCLUSIVE with --strict)
  2    unusable input: a bad file, option or spec; a model fingerprint mismatch
  3    internal error (please report it; --debug or LIFEDET_DEBUG=1 shows the traceback)
  130  interrupted (Ctrl-C)"""


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad options already; keep its message short and ours consistent."""

    def error(self, message: str):  # pragma: no cover - exercised through the CLI tests
        self.print_usage(sys.stderr)
        self.exit(ExitCode.INPUT, f"lifedet: error: {message}\n")


def commands() -> list:
    """The sub-command modules, in `--help` order."""
    import pkgutil

    mods = [importlib.import_module(f"{__name__}.{m.name}") for m in pkgutil.iter_modules(__path__)
            if m.name not in HELPERS]
    return sorted((m for m in mods if hasattr(m, "register")), key=lambda m: (m.ORDER, m.NAME))


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lifedet", description="Verifiable autonomous science operations: "
                     "solve, simulate and verify life-detection policies.", epilog=EPILOG,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an internal error")
    no_cache_help = "neither read nor write the compiled-model cache or the CPD memo (lifedet cache info)"
    parser.add_argument("--no-cache", action="store_true", help=no_cache_help)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    modules = commands()
    for mod in modules:
        mod.register(sub)

    def honouring_no_cache(func):
        """`func(args)`, inside `lifedet.cachedir.disabled()` (both caches) when --no-cache was
        given: the switch is scoped to the command (a context variable), nothing global is set."""
        def run(args: argparse.Namespace):
            if not getattr(args, "no_cache", False):
                return func(args)
            from lifedet.cachedir import disabled

            with disabled():
                return func(args)
        return run

    def guarding_paths(func, p: argparse.ArgumentParser, derived):
        """`func(args)` after the tagged paths (and the module's derived ones) are checked: no
        output replaces an input, every output can be written (exit 2 before any work)."""
        def run(args: argparse.Namespace):
            from lifedet.cli.common import guard_paths, tagged_paths

            outs, dirs, ins = tagged_paths(p, args)
            d_outs: dict[str, str] = {}
            d_ins: dict[str, str] = {}
            if derived is not None:
                d_outs, d_ins = derived(args)
            args._lifedet_outputs = {**outs, **d_outs}
            guard_paths({**outs, **d_outs}, dirs, {**ins, **d_ins})
            return func(args)
        return run

    by_name = {mod.NAME: mod for mod in modules}
    for name, p in sub.choices.items():  # `lifedet solve ... --debug` works too
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of an internal error")
        p.add_argument("--no-cache", action="store_true", default=argparse.SUPPRESS,
                       help=no_cache_help)
        func = p.get_default("func")
        if func is not None:
            derived = getattr(by_name.get(name), "derived_paths", None)
            p.set_defaults(func=honouring_no_cache(guarding_paths(func, p, derived)))
            p.set_defaults(_lifedet_parser=p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit code (the console script exits with it)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, or a bad option (argparse already printed why)
        return int(e.code or 0)
    debug = args.debug or os.environ.get("LIFEDET_DEBUG", "") not in ("", "0")
    try:
        return int(args.func(args) or 0)
    except OutputFileError as e:  # an output that could not be written: name the flag too
        from lifedet.cli.common import flag_of_path

        p = getattr(args, "_lifedet_parser", None)
        flag = None if p is None else flag_of_path(p, args, e.path, getattr(args, "_lifedet_outputs", None))
        print(f"lifedet: error: {flag + ' ' if flag else ''}{e}", file=sys.stderr)
        return ExitCode.INPUT
    except FingerprintMismatch as e:
        print(f"lifedet: error: {e} (use --allow-mismatch to proceed anyway)", file=sys.stderr)
        return ExitCode.INPUT
    except InputError as e:
        print(f"lifedet: error: {e}", file=sys.stderr)
        return ExitCode.INPUT
    except KeyboardInterrupt:
        print("lifedet: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    except BrokenPipeError:  # e.g. `lifedet model | head`
        return ExitCode.OK
    except Exception as e:  # a bug: never let it look like a verdict (exit 1)
        if debug:
            traceback.print_exc()
        where = "" if debug else " (run with --debug or LIFEDET_DEBUG=1 for the traceback)"
        print(f"lifedet: internal error: {type(e).__name__}: {e} — please report{where}",
              file=sys.stderr)
        return ExitCode.INTERNAL
