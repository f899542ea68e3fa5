"""Metrics of a run of rollouts: the headline pooled rates and the paper's metric.

* **Pooled** FNR = declared abiotic / declarations on biotic samples and FPR = declared biotic /
  declarations on abiotic samples, over all declarations of all episodes, with 95 % Wilson
  score intervals: classification error only (the headline).
* **Paper**: the metric as the authors' code computes it (docs/model.md §9.2–9.3): per-episode
  rates averaged over episodes, each accumulation while the sample is biotic counted as a missed
  detection, declarations at the last step not counted, episodes with an undefined rate skipped;
  and the FPR of the authors' final package version, which also counts accumulations on abiotic
  samples as false positives.
* Throughput: declarations per episode, steps and volume per declaration; zero-likelihood counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.simulate import Rollouts

WILSON_Z = 1.959963984540054  # two-sided 95 %


@dataclass(frozen=True)
class Rate:
    """k of n with a 95 % Wilson score interval; value is nan (interval [0, 1]) when n = 0."""

    k: int
    n: int
    value: float
    lo: float
    hi: float

    def to_dict(self) -> dict:
        return {"k": self.k, "n": self.n, "value": _num(self.value), "ci95": [self.lo, self.hi]}

    @classmethod
    def from_dict(cls, d: dict) -> Rate:
        """The inverse of `to_dict` (a null value is nan)."""
        lo, hi = d["ci95"]
        value = math.nan if d["value"] is None else float(d["value"])
        return cls(k=int(d["k"]), n=int(d["n"]), value=value, lo=float(lo), hi=float(hi))


def wilson(k: int, n: int, z: float = WILSON_Z) -> Rate:
    """Wilson score interval: (p̂ + z²/2n ± z·sqrt(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)."""
    if n == 0:
        return Rate(k=0, n=0, value=math.nan, lo=0.0, hi=1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return Rate(k=k, n=n, value=p, lo=max(0.0, centre - half), hi=min(1.0, centre + half))


@dataclass(frozen=True)
class PaperRate:
    """The mean over episodes of a per-episode rate; episodes where it is 0/0 are skipped."""

    value: float
    episodes: int  # episodes where the rate is defined
    undefined: int  # episodes skipped (0/0)

    def to_dict(self) -> dict:
        return {"value": _num(self.value), "episodes": self.episodes, "undefined": self.undefined}

    @classmethod
    def from_dict(cls, d: dict) -> PaperRate:
        """The inverse of `to_dict` (a null value is nan)."""
        value = math.nan if d["value"] is None else float(d["value"])
        return cls(value=value, episodes=int(d["episodes"]), undefined=int(d["undefined"]))


@dataclass(frozen=True)
class Metrics:
    episodes: int
    steps: int
    seed: int
    tp: int
    fn: int
    fp: int
    tn: int
    fnr: Rate
    fpr: Rate
    paper_fnr: PaperRate
    paper_fpr: PaperRate
    paper_fpr_package: PaperRate
    declarations_per_episode: float
    steps_per_declaration: float
    volume_per_declaration: float
    discarded_biotic: int
    discarded_abiotic: int
    zero_likelihood: int
    impossible_under_truth: int
    informative_uses: int
    mean_reward: float
    action_counts: dict[str, int]
    samples_lost: int | None = None  # to age (`[resources.sample_age]` only)
    starved_steps: int | None = None  # steps whose action lacked energy (`[resources.energy]`)

    @property
    def declarations(self) -> int:
        return self.tp + self.fn + self.fp + self.tn

    def to_dict(self) -> dict:
        return {
            "episodes": self.episodes, "steps": self.steps, "seed": self.seed,
            "declarations": self.declarations,
            "confusion": {"tp": self.tp, "fn": self.fn, "fp": self.fp, "tn": self.tn},
            "fnr": self.fnr.to_dict(), "fpr": self.fpr.to_dict(),
            "paper_fnr": self.paper_fnr.to_dict(), "paper_fpr": self.paper_fpr.to_dict(),
            "paper_fpr_package": self.paper_fpr_package.to_dict(),
            "declarations_per_episode": self.declarations_per_episode,
            "steps_per_declaration": _num(self.steps_per_declaration),
            "volume_per_declaration": _num(self.volume_per_declaration),
            "discarded_biotic": self.discarded_biotic, "discarded_abiotic": self.discarded_abiotic,
            "zero_likelihood": self.zero_likelihood,
            "impossible_under_truth": self.impossible_under_truth,
            "informative_uses": self.informative_uses,
            "mean_reward": self.mean_reward, "action_counts": dict(self.action_counts),
        } | {k: v for k, v in (("samples_lost", self.samples_lost),
                               ("starved_steps", self.starved_steps)) if v is not None}

    @classmethod
    def from_dict(cls, d: dict) -> Metrics:
        """The inverse of `to_dict` (null rates are nan). `declarations` is derived from the
        confusion counts; a stored value that disagrees with them is a ValueError."""
        c = d["confusion"]
        spd, vpd = d["steps_per_declaration"], d["volume_per_declaration"]
        m = cls(
            episodes=int(d["episodes"]), steps=int(d["steps"]), seed=int(d["seed"]),
            tp=int(c["tp"]), fn=int(c["fn"]), fp=int(c["fp"]), tn=int(c["tn"]),
            fnr=Rate.from_dict(d["fnr"]), fpr=Rate.from_dict(d["fpr"]),
            paper_fnr=PaperRate.from_dict(d["paper_fnr"]), paper_fpr=PaperRate.from_dict(d["paper_fpr"]),
            paper_fpr_package=PaperRate.from_dict(d["paper_fpr_package"]),
            declarations_per_episode=float(d["declarations_per_episode"]),
            steps_per_declaration=math.nan if spd is None else float(spd),
            volume_per_declaration=math.nan if vpd is None else float(vpd),
            discarded_biotic=int(d["discarded_biotic"]), discarded_abiotic=int(d["discarded_abiotic"]),
            zero_likelihood=int(d["zero_likelihood"]),
            impossible_under_truth=int(d["impossible_under_truth"]),
            informative_uses=int(d["informative_uses"]), mean_reward=float(d["mean_reward"]),
            action_counts={str(k): int(v) for k, v in d["action_counts"].items()},
            samples_lost=None if d.get("samples_lost") is None else int(d["samples_lost"]),
            starved_steps=None if d.get("starved_steps") is None else int(d["starved_steps"]),
        )
        if "declarations" in d and d["declarations"] != m.declarations:
            raise ValueError(f"declarations {d['declarations']} != tp + fn + fp + tn = {m.declarations}")
        return m


def _num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def paper_fpr_package(conf: np.ndarray, conf_last: np.ndarray, discarded: np.ndarray) -> PaperRate:
    """The FPR of the authors' final package version (commit 3177174, docs/model.md §9.2):
    every accumulation while the sample is abiotic also counts in ft. Not the headline, not the
    §9.3 paper metric; reported because the paper's FPR values are close to it."""
    c = conf - conf_last
    ft = c[:, 1, 0] + discarded[:, 0]
    return _macro(ft, ft + c[:, 0, 0])


def paper_rates(conf: np.ndarray, conf_last: np.ndarray, discarded: np.ndarray) -> tuple[PaperRate, PaperRate]:
    """The authors' per-episode counters (docs/model.md §9.2) and macro average (§9.3).

    Declarations made at the final step are not counted (their loop counts a declaration at the
    top of the next step). tt = declared biotic & biotic; tf = declared abiotic & biotic, plus
    one per accumulation while the sample is biotic; ft = declared biotic & abiotic; ff =
    declared abiotic & abiotic. FNR_e = tf/(tt+tf), FPR_e = ft/(ft+ff); reported: the mean over
    the episodes where each is defined, with the number skipped."""
    c = conf - conf_last
    tt, ff = c[:, 1, 1], c[:, 0, 0]
    tf = c[:, 0, 1] + discarded[:, 1]
    ft = c[:, 1, 0]
    return _macro(tf, tt + tf), _macro(ft, ft + ff)


def _macro(k: np.ndarray, n: np.ndarray) -> PaperRate:
    ok = n > 0
    v = float(np.mean(k[ok] / n[ok])) if ok.any() else math.nan
    return PaperRate(value=v, episodes=int(ok.sum()), undefined=int((~ok).sum()))


def metrics(r: Rollouts) -> Metrics:
    """Every metric of a run (two hidden classes: 0 abiotic / negative, 1 biotic / positive)."""
    tot = r.conf.sum(axis=0)  # [declared, truth]
    tp, fn, fp, tn = int(tot[1, 1]), int(tot[0, 1]), int(tot[1, 0]), int(tot[0, 0])
    n_decl = tp + fn + fp + tn
    pf, pp = paper_rates(r.conf, r.conf_last, r.discarded)
    return Metrics(
        episodes=r.episodes, steps=r.steps, seed=r.seed, tp=tp, fn=fn, fp=fp, tn=tn,
        fnr=wilson(fn, tp + fn), fpr=wilson(fp, fp + tn), paper_fnr=pf, paper_fpr=pp,
        paper_fpr_package=paper_fpr_package(r.conf, r.conf_last, r.discarded),
        declarations_per_episode=n_decl / r.episodes,
        steps_per_declaration=r.steps_to_declare / n_decl if n_decl else math.nan,
        volume_per_declaration=r.volume_to_declare / n_decl if n_decl else math.nan,
        discarded_biotic=int(r.discarded[:, 1].sum()), discarded_abiotic=int(r.discarded[:, 0].sum()),
        zero_likelihood=int(r.zero_likelihood.sum()), impossible_under_truth=int(r.impossible.sum()),
        informative_uses=int(r.informative_uses.sum()), mean_reward=float(r.reward.mean()),
        action_counts={n: int(c) for n, c in zip(r.action_names, r.action_counts)},
        samples_lost=None if r.lost is None else int(r.lost.sum()),
        starved_steps=None if r.starved is None else int(r.starved.sum()),
    )
