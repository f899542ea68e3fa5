"""Running (or resuming) a study into its folder, on any backend, interruptible."""
from __future__ import annotations

import contextlib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from lifedet.errors import InputError
from lifedet.experiments.study.draws import StudyInputs, check_draws, run_draw
from lifedet.experiments.study.folder import StudyFolder, identity
from lifedet.experiments.study.rows import NOMINAL, DrawRow
from lifedet.experiments.study.summary import StudySummary, summarise, write_summary


@dataclass(frozen=True)
class StudyResult:
    out: str
    summary: StudySummary
    computed: int  # draws computed by this run (the nominal row not counted)
    resumed: int  # draws found finished in the folder


def run(inp: StudyInputs, policy_path: str, out: str | Path, *, jobs: int = 1,
        scheduler: str | None = None, resume: bool = False, quiet: bool = False) -> StudyResult:
    """Run (or with `resume`, complete) the study into `out`. Everything is checked (inputs, the
    scheduler reachable, the folder's study) before the folder is created or changed. On
    KeyboardInterrupt the rows so far stay valid, a partial summary is written, and the
    interrupt is re-raised."""
    from lifedet.experiments.backends import probe_scheduler, run_unordered
    from lifedet.progress import ProgressBar

    cfg = inp.config
    if inp.policy is None:
        raise InputError("study: no policy")
    check_draws(cfg.draws)
    if scheduler is not None:
        probe_scheduler(scheduler)  # an unreachable cluster is an input error, before any file
    folder = StudyFolder(out)
    ident = identity(inp)
    manifest = {"identity": ident, "draws": cfg.draws, "policy": policy_path,
                "specs": None if inp.verifier is None else inp.verifier.specs}
    rows, nominal = folder.start(manifest, resume)
    done = {r.draw for r in rows}
    todo = ([NOMINAL] if nominal is None else []) + [i for i in range(cfg.draws) if i not in done]
    resumed = len(rows)
    bar = ProgressBar(len(todo), "study", quiet=quiet)
    by_draw = {r.draw: r for r in rows}
    computed = 0
    results = run_unordered(run_draw, inp, todo, jobs=jobs, scheduler=scheduler, tag="lifedet-study")
    try:
        for row in results:
            folder.append(row, ident, cfg.resolve)
            if row.draw == NOMINAL:
                nominal = row
            else:
                by_draw[row.draw] = row
                computed += 1
            bar.update(note=_failing_note(by_draw.values(), nominal, inp.verifier is not None))
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):
            results.close()
        # the files as written (a row may have reached rows.jsonl but not yet rows.csv)
        kept = folder.rows(manifest)
        folder.rewrite(kept, ident, cfg.resolve)
        write_summary(folder, summarise(kept, nominal, manifest), kept, figures=False)
        raise
    rows = [by_draw[k] for k in sorted(by_draw)]
    folder.rewrite(rows, ident, cfg.resolve)  # sorted: the same bytes whatever the backend
    summary = summarise(rows, nominal, manifest)
    write_summary(folder, summary, rows, figures=True)
    return StudyResult(out=str(out), summary=summary, computed=computed, resumed=resumed)


def _failing_note(rows: Iterable[DrawRow], nominal: DrawRow | None, verified: bool) -> str:
    if not verified:
        return ""
    if nominal is None:
        return "nominal verdicts pending"
    bad = {p.id for p in nominal.properties if p.status == "VIOLATED"}
    n = sum(any(p.status == "VIOLATED" and p.id not in bad for p in r.properties) for r in rows)
    return f"{n} failing draws"
