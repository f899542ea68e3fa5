"""`lifedet cache info|clear`: the compiled-model cache (`lifedet.modelcache`) and the CPD memo
(`lifedet.cpdcache`)."""
from __future__ import annotations

import argparse

from lifedet import jsonsafe
from lifedet.errors import ExitCode

NAME = "cache"
ORDER = 90


def register(sub) -> None:
    p = sub.add_parser(NAME, help="show or clear the compiled-model cache",
                       description="Compiled models (the instrument likelihoods pgmpy infers) are "
                       "cached in $LIFEDET_CACHE_DIR/models, else in the user cache folder, and "
                       "the discretised Beta/Gaussian CPDs of missions in .../cpds; "
                       "--no-cache or LIFEDET_NO_CACHE=1 bypasses both.")
    p.add_argument("action", choices=("info", "clear"),
                   help="info: the folder and its entries; clear: delete every entry")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet import cpdcache, modelcache

    if args.action == "clear":
        n, freed = modelcache.clear()
        folder = str(modelcache.entries_dir())
        cn, cfreed = cpdcache.clear()
        cfolder = str(cpdcache.entries_dir())
        if args.json:
            print(jsonsafe.dumps({"folder": folder, "removed": n, "bytes": freed,
                              "cpds": {"folder": cfolder, "removed": cn, "bytes": cfreed}}, indent=2))
        else:
            print(f"removed {n} file{'s' * (n != 1)} ({_size(freed)}) from {folder}\n"
                  f"removed {cn} CPD memo file{'s' * (cn != 1)} ({_size(cfreed)}) from {cfolder}")
        return ExitCode.OK
    d = modelcache.info()
    if args.json:
        print(jsonsafe.dumps(d, indent=2))
        return ExitCode.OK
    import os

    state = "on" if d["enabled"] else (f"off ({modelcache.ENV_OFF} is set)"
                                       if os.environ.get(modelcache.ENV_OFF, "") not in ("", "0")
                                       else "off (--no-cache)")
    lines = [f"folder   {d['folder']}  (from {d['from']})",
             f"cache    {state}",
             f"entries  {d['count']}, {_size(d['bytes'])}"
             + (f"; {d['temporary_files']} leftover temporary file(s)" if d["temporary_files"] else ""),
             f"cpds     {d['cpds']['count']}, {_size(d['cpds']['bytes'])}  (the CPD memo, {d['cpds']['folder']})"
             + (f"; {d['cpds']['temporary_files']} leftover temporary file(s)"
                if d["cpds"]["temporary_files"] else ""),
             "versions " + ", ".join(f"{k} {v}" for k, v in d["versions"].items())]
    for e in d["entries"]:
        if e["readable"]:
            lines.append(f"  {e['file']}  {e['mission']}  {_size(e['bytes'])}  {e['modified']}  "
                         f"fingerprint {e['fingerprint'][:16]}…")
        else:
            lines.append(f"  {e['file']}  unreadable ({e['problem']}): rebuilt when next used")
    print("\n".join(lines))
    return ExitCode.OK


def _size(n: int) -> str:
    return f"{n / 1024:.1f} KiB" if n < 2**20 else f"{n / 2**20:.1f} MiB"
