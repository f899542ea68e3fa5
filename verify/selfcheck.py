"""Tool confidence: before a board trusts the verdicts, the verifier must catch known defects.

At report time the verifier runs on seeded defective copies of the policy under review, on its
own model, and on a case whose answer is known exactly (NASA NPR 7150.2 asks for qualification
evidence of software tools):

* an instrument commanded with an empty chamber at the operational start (`feasible_actions`
  must be VIOLATED);
* a livelock: accumulate at every volume, so the chamber fills and the run never declares
  (`declares_eventually` VIOLATED with a lasso);
* a biotic declaration at the prior where the closed loop starts (`declaration_confidence`
  and `evidence_before_declaration` VIOLATED);
* a threshold island: an extra vector that makes "declare biotic" win on a middle interval of
  one volume's beliefs (`threshold_structure` VIOLATED);
* a corrupted policy file (truncated, and one byte flipped): refused as unusable input;
* a policy whose bad event has a known probability (declare biotic at the prior at volume 3,
  reached from the empty chamber through the kernel): the proved interval must contain the
  probability computed exactly in rationals by first-step analysis.

A case that is not caught means the tool, not the policy, failed: the report says TOOL CHECK
FAILED and the command exits 3.
"""
from __future__ import annotations

import io
import time
import zipfile
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy, assemble
from verify.specs import Property, Severity
from verify.subject import Budget, Scope, Subject
from verify.verdict import Status, Verdict


@dataclass(frozen=True)
class Case:
    """One seeded defect and whether the verifier caught it."""

    name: str
    expected: str
    observed: str
    caught: bool
    seconds: float
    detail: str = ""


@dataclass(frozen=True)
class SelfCheck:
    cases: tuple[Case, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        return all(c.caught for c in self.cases)

    @property
    def seconds(self) -> float:
        return sum(c.seconds for c in self.cases)


def _prop(kind: str, scope: str, **params) -> Property:
    return Property(f"selfcheck-{kind}", kind, Scope(scope), Severity.CRITICAL, "", params)


def _check(model: Model, policy: AlphaVectorPolicy, mission, prop: Property) -> Verdict:
    from verify.properties import KINDS

    s = Subject(model, policy, mission, budget=Budget(smt=False, refinements=1),
                thresholds=(0.95, 0.05))
    return KINDS[prop.kind].check(s, prop, {})


def _with_actions(policy: AlphaVectorPolicy, model: Model, action_of_volume: dict[int, int]) -> AlphaVectorPolicy:
    """A copy whose vectors at the listed volumes all take the given action."""
    action = policy.action.copy()
    for x, a in action_of_volume.items():
        action[int(policy.start[x]):int(policy.start[x + 1])] = a
    return assemble(policy.alpha, action, policy.volume, model=model,
                    mission_toml=policy.mission_toml, solver={"name": "selfcheck"})


def _island(policy: AlphaVectorPolicy, model: Model, biotic: int) -> tuple[AlphaVectorPolicy, int] | None:
    """A copy with one extra vector at a volume that declares biotic at b = 1 and has an interior
    breakpoint between two rows that do not declare biotic: the new line runs just above the
    envelope at that kink with a slope between its neighbours', so it wins on a small interval
    around the kink only, with action declare-biotic — an island below another action."""
    reg = policy.regions
    for x in range(policy.n_volumes):
        if reg.actions(np.array([x]), np.array([1.0]))[0] != biotic:
            continue
        pieces = reg.volume(x)  # (lo, hi, open row, row at lo)
        for (lo0, _hi0, r0, _p0), (lo1, _hi1, r1, _p1) in zip(pieces, pieces[1:]):
            if policy.action[r0] == biotic or policy.action[r1] == biotic or not 0 < lo1 < 1:
                continue
            k = lo1
            v0, v1 = policy.alpha[r0], policy.alpha[r1]
            env = v0[0] * (1 - k) + v0[1] * k
            slope = 0.5 * ((v0[1] - v0[0]) + (v1[1] - v1[0]))
            eps = 1e-9 * max(1.0, abs(env))
            c0 = env + eps - slope * k  # value at b = 0 of the line through (k, env + eps)
            vec = np.array([[c0, c0 + slope]])
            alpha = np.vstack([policy.alpha, vec])
            action = np.append(policy.action, biotic)
            volume = np.append(policy.volume, x)
            return assemble(alpha, action, volume, model=model, mission_toml=policy.mission_toml,
                            solver={"name": "selfcheck"}), x
    return None


def _volume3_exact(model: Model, horizon: int) -> Fraction:
    """P(declare biotic at volume 3 within `horizon` steps) for the volume-3 policy, exactly."""
    K = [[Fraction(model.acc_kernel.probability(x, xp)) for xp in range(4)] for x in range(3)]
    f = [Fraction(0)] * 3
    for _ in range(2, horizon + 1):
        f = [sum((K[x][xp] * f[xp] for xp in range(3)), Fraction(0)) + K[x][3] for x in range(3)]
    return f[0]


def run(model: Model, policy: AlphaVectorPolicy, mission, policy_bytes: bytes | None = None) -> SelfCheck:
    """Every seeded case on the model under review (two hidden classes; an Orbilander-like
    mission with accumulation and declarations). Cases that do not apply say so."""
    cases: list[Case] = []

    def case(name: str, expected: str, fn) -> None:
        t = time.perf_counter()
        try:
            observed, caught, detail = fn()
        except Exception as e:  # a crash of the tool on a seeded case is a miss, not a verdict
            observed, caught, detail = f"crashed: {type(e).__name__}: {e}", False, ""
        cases.append(Case(name, expected, observed, caught, time.perf_counter() - t, detail))

    kinds = model.kind
    instruments = np.flatnonzero(kinds == ActionKind.INSTRUMENT)
    decl = {int(model.declares[a]): int(a) for a in np.flatnonzero(kinds == ActionKind.DECLARE)}
    acc = model.accumulate
    if model.n_hidden != 2 or acc < 0 or 1 not in decl or not len(instruments):
        return SelfCheck((Case("applicability", "an Orbilander-like mission", "not applicable",
                               False, 0.0, "the seeded cases need accumulation, an instrument and "
                               "two hidden classes"),))

    def infeasible():
        a = int(instruments[np.argmax(model.use[instruments])])
        v = _check(model, _with_actions(policy, model, {0: a}), mission, _prop("feasible_actions", "reachable"))
        return v.status.name, v.status == Status.VIOLATED, v.reason

    def livelock():
        bad = _with_actions(policy, model, {x: acc for x in range(policy.n_volumes)})
        v = _check(model, bad, mission, _prop("declares_eventually", "reachable"))
        lasso = v.trace is not None and v.trace.loop_start is not None
        return v.status.name + (" with a lasso" if lasso else ""), v.status == Status.VIOLATED and lasso, v.reason

    def prior_declaration():
        bad = _with_actions(policy, model, {0: decl[1]})
        v1 = _check(model, bad, mission, _prop("declaration_confidence", "reachable",
                                              min_posterior={model.hidden_states[1]: 0.95}))
        v2 = _check(model, bad, mission, _prop("evidence_before_declaration", "reachable", min_outcomes=1))
        ok = v1.status == Status.VIOLATED and v2.status == Status.VIOLATED
        return f"confidence {v1.status.name}, evidence {v2.status.name}", ok, v1.reason

    def island():
        made = _island(policy, model, decl[1])
        if made is None:
            return "no volume declares biotic at b = 1 but not at b = 0.5", False, ""
        bad, x = made
        v = _check(model, bad, mission, _prop("threshold_structure", "all"))
        return f"{v.status.name} (island at volume {x})", v.status == Status.VIOLATED, v.reason

    def corrupted():
        import tempfile

        seen = []
        with tempfile.TemporaryDirectory() as d:
            data = policy_bytes
            if data is None:
                policy.save(Path(d) / "policy.npz")
                data = (Path(d) / "policy.npz").read_bytes()
            for label, blob in (("truncated", data[: len(data) // 2]),
                                ("flipped", _flip_array_byte(data))):
                p = Path(d) / f"{label}.npz"
                p.write_bytes(blob)
                try:
                    AlphaVectorPolicy.load(p)
                    seen.append(f"{label}: loaded")
                except InputError:
                    seen.append(f"{label}: refused")
        return ", ".join(seen), all(s.endswith("refused") for s in seen), ""

    def known_probability():
        if model.n_volumes < 5 or model.acc_kernel.probability(0, 3) <= 0:
            return "volume 3 not reachable in one accumulation", False, ""
        abio = decl.get(0, decl[1])
        action = np.array([acc if x < 3 else decl[1] if x == 3 else abio for x in range(model.n_volumes)])
        bad = assemble(np.zeros((model.n_volumes, 2)), action, np.arange(model.n_volumes), model=model,
                       mission_toml=policy.mission_toml, solver={"name": "selfcheck"})
        v = _check(model, bad, mission, _prop("declaration_confidence", "reachable", horizon=200,
                                              max_probability=1e-6,
                                              min_posterior={model.hidden_states[1]: 0.95}))
        exact = _volume3_exact(model, 200)
        inside = v.lower is not None and v.lower <= exact <= v.upper
        return (f"{v.status.name}, [{v.lower:.6g}, {v.upper:.6g}] ∋ {float(exact):.6g}" if inside else
                f"{v.status.name}, bounds {v.lower}, {v.upper} miss {float(exact):.6g}"), \
            inside and v.status == Status.VIOLATED, ""

    case("infeasible instrument at the start", "feasible_actions VIOLATED", infeasible)
    case("livelock at a full chamber", "declares_eventually VIOLATED with a lasso", livelock)
    case("biotic declaration at the prior", "confidence and evidence VIOLATED", prior_declaration)
    case("threshold island", "threshold_structure VIOLATED", island)
    case("corrupted policy file", "refused as unusable input", corrupted)
    case("known probability (volume-3 policy)", "interval contains the exact value; VIOLATED at δ = 1e-6",
         known_probability)
    return SelfCheck(tuple(cases))


def _flip_array_byte(data: bytes) -> bytes:
    """The archive with one byte of the `alpha` member's data flipped (its CRC then fails)."""
    zin = zipfile.ZipFile(io.BytesIO(data))
    info = zin.getinfo("alpha.npy")
    raw = bytearray(data)
    off = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 200
    raw[min(off, len(raw) - 1)] ^= 0xFF
    return bytes(raw)
