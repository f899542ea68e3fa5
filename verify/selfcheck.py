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
  reached from the empty chamber through the kernel; without accumulation, as in Tiger: use an
  instrument at the prior, then declare on its outcome): the proved interval must contain the
  probability computed exactly in rationals by first-step analysis.

Each case is built for the model in hand: the livelock uses `accumulate` where the model has
it, else an action that never declares (Tiger's `listen`); the prior declaration is of whichever
class the model declares; the island is seeded into the policy under review or, when that
policy has no suitable region, into a threshold policy built for the check. A case that
cannot be built for the model (no instrument consumes sample, so none is infeasible at the
start; no accumulation kernel to compute the exact probability over; more than two hidden
classes) is reported *not applicable* with the reason — never counted as a miss.

A case that applies and is not caught means the tool, not the policy, failed: the report says
TOOL CHECK FAILED and the command exits 3.
"""
from __future__ import annotations

import dataclasses
import io
import time
import zipfile
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy, assemble
from verify.regions.exact import ExactRegions, certify
from verify.specs import Property, Severity
from verify.subject import Budget, Scope, Subject
from verify.verdict import Status, Verdict


@dataclass(frozen=True)
class Case:
    """One seeded defect and whether the verifier caught it; a case that cannot be built for
    the model is not `applicable` (its `observed` says why) and is never a miss."""

    name: str
    expected: str
    observed: str
    caught: bool
    seconds: float
    detail: str = ""
    applicable: bool = True


class NotApplicable(Exception):
    """Raised by a case builder: the case cannot be built for this model (the message says why)."""


@dataclass(frozen=True)
class SelfCheck:
    cases: tuple[Case, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        """Every case that applies to the model was caught."""
        return all(c.caught for c in self.cases if c.applicable)

    @property
    def applicable(self) -> tuple[Case, ...]:
        return tuple(c for c in self.cases if c.applicable)

    @property
    def caught(self) -> int:
        return sum(1 for c in self.cases if c.applicable and c.caught)

    @property
    def seconds(self) -> float:
        return sum(c.seconds for c in self.cases)


def _prop(kind: str, scope: str, **params) -> Property:
    return Property(f"selfcheck-{kind}", kind, Scope(scope), Severity.CRITICAL, "", params)


def _subject(model: Model, policy: AlphaVectorPolicy, mission, same_rows: ExactRegions | None = None) -> Subject:
    """The run a seeded case is checked in. `same_rows`: the exact regions of a policy with the
    same vectors (only actions seeded): the envelope depends on the vectors alone, so they are
    reused with the new actions instead of being recomputed state by state."""
    s = Subject(model, policy, mission, budget=Budget(smt=False, refinements=1),
                thresholds=(0.95, 0.05))
    if same_rows is not None:
        s.__dict__["regions"] = dataclasses.replace(same_rows, action_of_row=np.asarray(policy.action))
    return s


def _check(model: Model, policy: AlphaVectorPolicy, mission, prop: Property,
           s: Subject | None = None) -> Verdict:
    from verify.properties import KINDS

    s = _subject(model, policy, mission) if s is None else s
    v = KINDS[prop.kind].check(s, prop, {})
    s.drop_refined()
    return v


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


def run(case) -> SelfCheck:
    """Every seeded case, built for the model under review (`case`: the opened
    `lifedet.policy.PolicyCase`); a case the model cannot carry is reported not applicable,
    with the reason."""
    model, policy, mission = case.model, case.policy, case.mission
    cases: list[Case] = []
    base: dict[str, ExactRegions] = {}

    def seeded(actions: dict[int, int]) -> tuple[AlphaVectorPolicy, Subject]:
        """The policy with `actions` forced at their states, and its run (the base's regions)."""
        if "regions" not in base:
            base["regions"] = certify(policy)
        bad = _with_actions(policy, model, actions)
        same = np.array_equal(bad.alpha, policy.alpha) and np.array_equal(bad.start, policy.start)
        return bad, _subject(model, bad, mission, base["regions"] if same else None)

    def case_(name: str, expected: str, fn) -> None:
        t = time.perf_counter()
        applicable = True
        try:
            observed, caught, detail = fn()
        except NotApplicable as e:
            observed, caught, detail, applicable = f"not applicable: {e}", False, "", False
        except Exception as e:  # a crash of the tool on a seeded case is a miss, not a verdict
            observed, caught, detail = f"crashed: {type(e).__name__}: {e}", False, ""
        cases.append(Case(name, expected, observed, caught, time.perf_counter() - t, detail, applicable))

    def corrupted():
        data = case.data or policy.to_bytes()
        seen = []
        for label, blob in (("truncated", data[: len(data) // 2]), ("flipped", _flip_array_byte(data))):
            try:
                AlphaVectorPolicy.from_bytes(blob, f"<{label} copy of the policy>")
                seen.append(f"{label}: loaded")
            except InputError:
                seen.append(f"{label}: refused")
        return ", ".join(seen), all(s.endswith("refused") for s in seen), ""

    if model.n_hidden != 2:
        why = (f"the seeded policies are built for two hidden classes; this model has "
               f"{model.n_hidden}")
        for name, expected in (("infeasible instrument at the start", "feasible_actions VIOLATED"),
                               ("livelock", "declares_eventually VIOLATED with a lasso"),
                               ("declaration at the prior", "confidence and evidence VIOLATED"),
                               ("threshold island", "threshold_structure VIOLATED"),
                               ("known probability", "interval contains the exact value")):
            cases.append(Case(name, expected, f"not applicable: {why}", False, 0.0, "", False))
        case_("corrupted policy file", "refused as unusable input", corrupted)
        return SelfCheck(tuple(cases))

    kinds = model.kind
    instruments = np.flatnonzero(kinds == ActionKind.INSTRUMENT)
    decl = {int(model.declares[a]): int(a) for a in np.flatnonzero(kinds == ActionKind.DECLARE)}
    acc = model.accumulate
    # the declared class the prior-declaration case uses: class 1 where declared ("biotic")
    cls = next((c for c in (1, 0) if c in decl and float(model.prior[c]) < 0.95), None)
    cls_name = model.hidden_states[cls] if cls is not None else model.hidden_states[1]

    s0 = model.start_state  # the operational start (x = 0 without resources)

    def infeasible():
        bad = instruments[~model.feasible[instruments, s0]] if len(instruments) else instruments
        if not len(bad):
            raise NotApplicable("every instrument can run with an empty chamber in this model "
                                "(none consumes more sample than the start holds), so no "
                                "infeasible command can be seeded")
        a = int(bad[np.argmax(model.use[bad])])
        bad, sub = seeded({s0: a})
        v = _check(model, bad, mission, _prop("feasible_actions", "reachable"), sub)
        return v.status.name, v.status == Status.VIOLATED, v.reason

    # the livelock repeats accumulate where the model has it, else an action that never declares
    # and can always run (Tiger's listen)
    loops = [int(a) for a in np.flatnonzero(kinds != ActionKind.DECLARE) if model.feasible[a].all()]
    loop_action = acc if acc >= 0 else (loops[0] if loops else None)

    def livelock():
        if loop_action is None:
            raise NotApplicable("no action other than a declaration can run at every volume")
        bad, sub = seeded({x: loop_action for x in range(policy.n_volumes)})
        v = _check(model, bad, mission, _prop("declares_eventually", "reachable"), sub)
        lasso = v.trace is not None and v.trace.loop_start is not None
        # a full chamber is a fixed point: the witness is a lasso; a belief random walk (Tiger's
        # listening) has none in general: the witness is a trace into a closed non-declaring set
        found = lasso if acc >= 0 else v.trace is not None
        shown = " with a lasso" if lasso else " with a trace" if v.trace is not None else ""
        return v.status.name + shown, v.status == Status.VIOLATED and found, v.reason

    def prior_declaration():
        if cls is None:
            raise NotApplicable("no declared class has a prior below 0.95, so a declaration at the "
                                "prior can meet a 95 % confidence threshold")
        bad, sub = seeded({s0: decl[cls]})
        v1 = _check(model, bad, mission, _prop("declaration_confidence", "reachable",
                                              min_posterior={cls_name: 0.95}), sub)
        v2 = _check(model, bad, mission, _prop("evidence_before_declaration", "reachable", min_outcomes=1), sub)
        ok = v1.status == Status.VIOLATED and v2.status == Status.VIOLATED
        return f"confidence {v1.status.name}, evidence {v2.status.name}", ok, v1.reason

    def island():
        if 1 not in decl:
            raise NotApplicable(f"the model declares no '{model.hidden_states[1]}' (class 1), the "
                                "side of the belief axis an island is seeded on")
        made = _island(policy, model, decl[1])
        where = ""
        if made is None:  # this policy has no suitable region: seed a threshold policy instead
            base = _threshold_policy(policy, model, decl)
            made = None if base is None else _island(base, model, decl[1])
            where = ", seeded into a threshold policy built for the check"
            if made is None:
                raise NotApplicable("no volume where an action other than a declaration can run "
                                    "beside the declarations")
        bad, x = made
        v = _check(model, bad, mission, _prop("threshold_structure", "all"))
        at = f"volume {x}" if model.space.trivial else model.space.label(x)
        return f"{v.status.name} (island at {at}{where})", v.status == Status.VIOLATED, v.reason

    def known_probability():
        if acc < 0:
            return _measure_then_declare(model, policy, mission, decl)
        if 1 not in decl:
            raise NotApplicable(f"the model declares no '{model.hidden_states[1]}' (class 1)")
        if not model.space.trivial:
            raise NotApplicable("the exact value of the volume-3 case is computed for a model "
                                "whose observed state is the volume alone; this one also "
                                "observes energy or sample age")
        if model.n_volumes < 5 or model.acc_kernel.probability(0, 3) <= 0:
            raise NotApplicable("volume 3 is not reachable in one accumulation from the empty chamber")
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

    case_("infeasible instrument at the start", "feasible_actions VIOLATED", infeasible)
    if acc >= 0:
        case_("livelock at a full chamber", "declares_eventually VIOLATED with a lasso", livelock)
    else:
        case_("livelock" if loop_action is None else f"livelock ({model.action_names[loop_action]} forever)",
             "declares_eventually VIOLATED with a trace", livelock)
    case_(f"{cls_name} declaration at the prior", "confidence and evidence VIOLATED", prior_declaration)
    case_("threshold island", "threshold_structure VIOLATED", island)
    case_("corrupted policy file", "refused as unusable input", corrupted)
    case_("known probability (volume-3 policy)" if acc >= 0 else "known probability (measure, then declare)",
         "interval contains the exact value; VIOLATED at δ = 1e-6", known_probability)
    return SelfCheck(tuple(cases))


MEASURE_HORIZON = 7  # short: the exact value stays well inside (0, 1) (Tiger: 7/8)


def _measure_then_declare(model: Model, policy: AlphaVectorPolicy, mission, decl: dict[int, int]):
    """The known-probability case for a model without accumulation: at the prior use an
    instrument that consumes nothing, then declare class 1 if its outcome raised the belief,
    class 0 if it lowered it. In the verifier's closed loop a declaration starts a new sample at
    the prior (for `terminal` missions too: a campaign of samples). The bad event — a class-1
    declaration below the confidence threshold within MEASURE_HORIZON steps — has a probability
    that first-step analysis gives exactly in rationals:
    f(k) = p_bad + p_decl·f(k−2) + p_stay·f(k−1) for k ≥ 2, f(0) = f(1) = 0."""
    if 1 not in decl:
        raise NotApplicable(f"the model declares no '{model.hidden_states[1]}' (class 1)")
    prior = Fraction(float(model.prior[1]))
    best = None
    for a in np.flatnonzero(model.kind == ActionKind.INSTRUMENT):
        if model.use[a] != 0 or not model.feasible[a].all():
            continue
        post = []
        for lik in np.asarray(model.obs[a], dtype=float):
            po = (1 - prior) * Fraction(float(lik[0])) + prior * Fraction(float(lik[1]))
            if po > 0:
                post.append((prior * Fraction(float(lik[1])) / po, po))
        up = [b for b, _ in post if b > prior]
        if up and (0 in decl or not any(b < prior for b, _ in post)):
            best = (int(a), post)
            break
    if best is None:
        raise NotApplicable("no instrument that consumes nothing has an outcome that raises the "
                            "belief (with a declaration for the outcomes that lower it)")
    a, post = best
    hi = min(b for b, _ in post if b > prior)
    lo = max((b for b, _ in post if b < prior), default=Fraction(0))
    if hi - prior < Fraction(1, 10**9) or (lo > 0 and prior - lo < Fraction(1, 10**9)):
        raise NotApplicable("the instrument's outcomes move the belief by less than 1e-9")
    top = max(b for b, _ in post if b > prior)
    thr = Fraction(95, 100) if hi < Fraction(95, 100) else (top + 1) / 2
    if not hi < thr < 1:
        raise NotApplicable("an outcome makes class 1 certain, so no declaration of it is below "
                            "a confidence threshold")
    t1, t0 = float((prior + hi) / 2), float((lo + prior) / 2)
    rows = [([0.0, 0.0], a), ([-t1, 1.0 - t1], decl[1])] + ([([t0, t0 - 1.0], decl[0])] if 0 in decl else [])
    X = policy.n_volumes
    bad = assemble(np.array([r for r, _ in rows] * X), np.array([act for _, act in rows] * X),
                   np.repeat(np.arange(X), len(rows)), model=model, mission_toml=policy.mission_toml,
                   solver={"name": "selfcheck"})
    want = [(b, a if b == prior else decl[1] if b > prior else decl[0]) for b, _ in post]
    got = bad.regions.actions(np.zeros(len(want), dtype=np.int64), np.array([float(b) for b, _ in want]))
    if [int(g) for g in got] != [w for _, w in want]:
        return "the seeded policy does not act as built (a tool defect)", False, ""
    p_bad = sum((p for b, p in post if prior < b < thr), Fraction(0))
    p_stay = sum((p for b, p in post if b == prior), Fraction(0))
    p_decl = 1 - p_stay - p_bad
    f = [Fraction(0), Fraction(0)]
    for k in range(2, MEASURE_HORIZON + 1):
        f.append(p_bad + p_decl * f[k - 2] + p_stay * f[k - 1])
    exact = f[MEASURE_HORIZON]
    v = _check(model, bad, mission, _prop("declaration_confidence", "reachable", horizon=MEASURE_HORIZON,
                                          max_probability=1e-6,
                                          min_posterior={model.hidden_states[1]: float(thr)}))
    inside = v.lower is not None and v.lower <= exact <= v.upper
    what = f"{model.action_names[a]} then declare, horizon {MEASURE_HORIZON}"
    return (f"{v.status.name}, [{v.lower:.6g}, {v.upper:.6g}] ∋ {float(exact):.6g} ({what})" if inside else
            f"{v.status.name}, bounds {v.lower}, {v.upper} miss {float(exact):.6g} ({what})"), \
        inside and v.status == Status.VIOLATED and exact > Fraction(1, 10**6), ""


def _threshold_policy(policy: AlphaVectorPolicy, model: Model, decl: dict[int, int]) -> AlphaVectorPolicy | None:
    """A threshold policy for the island case when the policy under review has no region to
    seed it in (e.g. it never declares): at every volume declare class 0 below b = 1/4 and
    class 1 above 3/4, and at the first volume where some other action can run, that action
    in between — two adjacent rows that do not declare class 1, where `_island` plants one."""
    middle = [(x, int(a)) for x in range(policy.n_volumes)
              for a in np.flatnonzero(model.kind != ActionKind.DECLARE) if model.feasible[a, x]]
    if not middle:
        return None
    x0, m = middle[0]
    low = decl.get(0)
    alpha, action, volume = [], [], []
    for x in range(policy.n_volumes):
        rows = ([([0.0, -1.0], low)] if low is not None else []) + [([-1.0, 0.0], decl[1])]
        if x == x0:
            rows.append(([-0.25, -0.25], m))
            if low is None:  # a second non-declaring row below the first: the pair to split
                rows.append(([0.0, -0.5], m))
        for a, act in rows:
            alpha.append(a)
            action.append(act)
            volume.append(x)
    return assemble(np.array(alpha), np.array(action), np.array(volume), model=model,
                    mission_toml=policy.mission_toml, solver={"name": "selfcheck"})


def _flip_array_byte(data: bytes) -> bytes:
    """The archive with one byte of the `alpha` member's data flipped (its CRC then fails)."""
    zin = zipfile.ZipFile(io.BytesIO(data))
    info = zin.getinfo("alpha.npy")
    raw = bytearray(data)
    off = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 200
    raw[min(off, len(raw) - 1)] ^= 0xFF
    return bytes(raw)
