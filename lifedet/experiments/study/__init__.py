"""`lifedet study robustness`: how a fixed policy holds up when the experts' CPDs are off.

The mission's `[uncertainty]` table (`lifedet.uncertainty`) says how far each CPD may be off.
Draw i (a function of (seed, i) alone) is one perturbed mission; for each draw the study

* **verifies** the fixed policy against the spec set with the draw's model in the verifier's
  place — the mechanism of `robust_to`: the same policy, the verifier's beliefs and outcome
  probabilities from the draw's likelihoods. The verifier's belief is a posterior that starts
  where the onboard belief starts, so its model keeps the planning prior (the draw's prior
  enters the simulation only). The verifier is not imported here (docs/architecture.md: only
  the CLI imports `verify`): the caller passes a `Verifier` (`verify.study.DrawVerifier`);
* **simulates** the policy as it flies: beliefs updated with the *planning* model's
  likelihoods, outcomes and life states drawn from the draw (`lifedet.simulate.environment(
  planning, mission, truth=draw)`), every draw with the same rollout seed (common random
  numbers: differences between draws are the models', not Monte Carlo noise);
* with `resolve`, **re-solves** SARSOP on the draw and simulates that policy on the same truth
  and seed: the difference in mean reward is the price of not knowing the model.

The nominal model runs the same way (row `draw = -1`, `nominal.json`) as the reference the
summary compares with. Work runs on a backend (`lifedet.experiments.backends`: in process, a
local pool, or Dask); rows are appended to DIR/rows.jsonl and DIR/rows.csv as they arrive
(each line written whole and flushed, with a digest of its content and of the study's
identity), so an interrupted study keeps what it finished and `resume=True` computes only the
missing draws — and any row that fails its digest. A finished study rewrites both files sorted
by draw, so its folder is byte-identical whatever the backend and worker count, then writes
summary.json, summary.txt and the figures (atomically).

Modules: `rows` (a draw's row, its digest, its CSV line), `draws` (what one draw computes, the
inputs, the `--draws` bound), `folder` (the study folder: manifest, reading rows, resuming),
`summary` (the numbers, summary.txt, the figures), `section` (the report's section), `runner`
(running a study on a backend).
"""
from __future__ import annotations

from lifedet.experiments.study.draws import MAX_DRAWS, StudyConfig, StudyInputs, Verifier, check_draws, inputs, run_draw
from lifedet.experiments.study.folder import (
                                             FIG_FAILURES,
                                             FIG_RATES,
                                             FILES,
                                             MANIFEST,
                                             NOMINAL_JSON,
                                             ROWS_CSV,
                                             ROWS_JSONL,
                                             STUDY_SCHEMA,
                                             STUDY_VERSION,
                                             SUMMARY_JSON,
                                             SUMMARY_TXT,
                                             StudyFolder,
                                             identity,
                                             read_rows,
)
from lifedet.experiments.study.rows import NOMINAL, DrawRow, PropertyResult, StudyRowWarning, VerdictRecord, study_key
from lifedet.experiments.study.runner import StudyResult, run
from lifedet.experiments.study.section import report_section
from lifedet.experiments.study.summary import Distribution, StudySummary, format_summary, load_summary, summarise

__all__ = ["MAX_DRAWS", "StudyConfig", "StudyInputs", "Verifier", "check_draws", "inputs", "run_draw",
           "FIG_FAILURES", "FIG_RATES", "FILES", "MANIFEST", "NOMINAL_JSON", "ROWS_CSV", "ROWS_JSONL",
           "STUDY_SCHEMA", "STUDY_VERSION", "SUMMARY_JSON", "SUMMARY_TXT", "StudyFolder", "identity",
           "read_rows", "NOMINAL", "DrawRow", "PropertyResult", "StudyRowWarning", "VerdictRecord",
           "study_key", "StudyResult", "run", "report_section", "Distribution", "StudySummary",
           "format_summary", "load_summary", "summarise"]
