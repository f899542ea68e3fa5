"""`energy_floor` and `sample_loss` against an exact enumeration of the closed loop.

The tiny power mission (capacity 3, energy 0..4, sample age 0..3; the mission text of
tests/lifedet/solvers/test_resources_reference.py, copied) is solved with SARSOP. The
probability of each bad event within a horizon is then computed here without the verifier:
a loop over (observed state, exact belief) pairs from the start point with the prior, the
policy's action from its regions (checked against the onboard executor), and the dynamics
re-derived from the Mission's numbers alone (`lifedet.resources`: recharge, then draw, floor
at 0; an instrument run at the age limit loses the sample). As in the verifier's closed loop
(`verify.abstraction.graph._expand`), a declaration or a lost sample starts a new sample at the
prior at the next state (energy drawn, age 0), accumulation too (a new volume). Horizon H
counts decisions: the event is the action at one of the first H states visited
(`verify.abstraction.iteration.bounded`); for energy that is "some state at steps 1..H is below
the reserve".

Variants: `brief` (the reference's mission: no bad event at all), `cheap-loss` (max_age 2,
no loss cost: losing the sample at the limit is optimal, so P(loss) > 0) and `drain`
(accumulation draws 2 against a recharge of 1: the pump can take the battery below its
reserve, so P(energy below the reserve) > 0).
"""
from __future__ import annotations

import json
import math
import re
from collections import defaultdict
from fractions import Fraction
from importlib.util import find_spec

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import solvers
from lifedet.bayesnet import instrument_likelihoods
from lifedet.cli import main
from lifedet.errors import InputError
from lifedet.kernel import accumulation_kernel
from lifedet.model import build_model
from lifedet.policy import assemble, in_memory
from verify.run import verify_policy
from verify.specs import open_specs
from verify.verdict import Status

SLACK = 1e-9  # float slack of a sound bound against the enumerated probability
H = 30  # the horizon of the comparisons

# ---------------------------------------------------------------------------------------------
# the missions: `tiny_power_text` in tests/conftest.py (variants brief, cheap-loss, drain)


@pytest.fixture(scope="module")
def solved(tiny_power_text):
    """Per variant: (mission, model, SARSOP policy), built once for the module."""
    cache = {}

    def get(name: str):
        if name not in cache:
            mission = M.loads(tiny_power_text(name), source=f"<tiny-power {name}>")
            model = build_model(mission)
            sol = solvers.run(model, "sarsop", precision=1e-6, timeout=60)
            assert sol.stop_reason == "precision"
            cache[name] = (mission, model, sol.to_policy(model, mission))
        return cache[name]

    return get


# ---------------------------------------------------------------------------------------------
# the dynamics from the Mission alone, and the exact closed loop


class Dynamics:
    """The resource rules of `lifedet.resources` read from the Mission's numbers and the
    instruments' likelihood tables (never the model's arrays)."""

    def __init__(self, m: M.Mission):
        assert m.choices.informative == "feasible" and len(m.hidden_states) == 2
        en, age = m.resources.energy, m.resources.sample_age
        assert en is not None and age is not None
        self.V, self.E, self.G = m.capacity, en.capacity, age.max_age
        self.nE, self.nG = self.E + 1, self.G + 1
        self.reserve, self.e0 = en.reserve, en.initial
        self.recharge = math.floor(en.recharge * (1.0 - en.degradation))
        p0, p1 = (Fraction(float(p)) for p in m.prior)
        self.prior = p1 / (p0 + p1)
        liks = instrument_likelihoods(m)
        # name -> (kind, use, draw, outcome table as exact fractions (index = outcome))
        self.actions: dict[str, tuple[str, int, int, list[tuple[Fraction, Fraction]] | None]] = {
            i.name: ("instrument", int(i.use), int(i.energy),
                     [(Fraction(float(a)), Fraction(float(b))) for a, b in np.asarray(L, dtype=float)])
            for i, L in zip(m.instruments, liks)}
        self.actions["accumulate"] = ("accumulate", 0, int(en.accumulate), None)
        for d in m.declarations:
            self.actions[d.name] = ("declare", 0, int(en.declare), None)
        acc = m.accumulation
        self.kernel = accumulation_kernel(self.V, acc.rate, acc.sd_fraction, acc.kernel, acc.support_sd).dense()

    def encode(self, v: int, e: int, g: int) -> int:
        return (v * self.nE + e) * self.nG + g

    def decode(self, x: int) -> tuple[int, int, int]:
        return x // (self.nE * self.nG), (x // self.nG) % self.nE, x % self.nG

    def energy_after(self, name: str, e: int) -> int:
        return max(min(e + self.recharge, self.E) - self.actions[name][2], 0)

    def low(self, name: str, s: tuple[int, int, int]) -> bool:
        """The energy event: the state, or what the action leaves, below the reserve."""
        return s[1] < self.reserve or self.energy_after(name, s[1]) < self.reserve

    def lost(self, name: str, s: tuple[int, int, int]) -> bool:
        """The age event: an instrument run at the age limit."""
        return self.actions[name][0] == "instrument" and s[2] == self.G

    def unpowered(self, name: str, e: int) -> bool:
        return min(e + self.recharge, self.E) - self.actions[name][2] < self.reserve

    def successors(self, name: str, s: tuple[int, int, int], b: Fraction):
        """[(probability, next state, next belief, outcome)] of the closed loop."""
        kind, use, _draw, table = self.actions[name]
        v, e, g = s
        e2 = self.energy_after(name, e)
        if kind == "declare":  # a new sample at the prior, same volume
            return [(1.0, (v, e2, 0), self.prior, None)]
        if kind == "accumulate":
            return [(float(p), (vp, e2, 0), self.prior, vp) for vp, p in enumerate(self.kernel[v]) if p > 0]
        nv = max(v - use, 0)
        if g == self.G:  # the sample is lost: a new one at the prior
            return [(1.0, (nv, e2, 0), self.prior, None)]
        if v < use or self.unpowered(name, e):  # infeasible: no information, still consumed
            return [(1.0, (nv, e2, g + 1), b, None)]
        out = []
        for o, (l0, l1) in enumerate(table):
            pz = (1 - b) * l0 + b * l1
            if pz > 0:
                out.append((float(pz), (nv, e2, g + 1), b * l1 / pz, o))
        return out

    def event(self, kind: str):
        return self.low if kind == "energy" else self.lost


def act(dyn: Dynamics, policy, nodes) -> list[int]:
    """The policy's actions at (state, exact belief) nodes: the regions' lookup at the float
    belief, which must agree with the onboard executor."""
    xs = np.array([dyn.encode(*s) for s, _ in nodes], dtype=np.int64)
    bs = np.array([float(b) for _, b in nodes])
    acts = [int(a) for a in policy.regions.actions(xs, bs)] if len(nodes) else []
    for x, b, a in zip(xs, bs, acts):
        assert policy.act(int(x), [1.0 - b, b]) == a, (int(x), b)
    return acts


def exact_probability(dyn: Dynamics, policy, names, start, horizon, kind: str) -> tuple[float, float]:
    """P(the bad event within `horizon` decisions from `start` at the prior), and the mass not
    yet decided. `horizon="sample"`: until the first declaration (iterated until at most 1e-15
    of the mass is left, or 5000 steps)."""
    bad = dyn.event(kind)
    layer: dict = {(start, dyn.prior): 1.0}
    hit = 0.0
    steps = 5000 if horizon == "sample" else int(horizon)
    for _ in range(steps):
        nodes = list(layer)
        nxt: dict = defaultdict(float)
        for (s, b), a in zip(nodes, act(dyn, policy, nodes)):
            p, name = layer[(s, b)], names[a]
            if bad(name, s):
                hit += p
                continue
            if horizon == "sample" and name.startswith("declare"):
                continue
            for q, s2, b2, _o in dyn.successors(name, s, b):
                nxt[(s2, b2)] += p * q
        layer = nxt
        if horizon == "sample" and sum(layer.values()) <= 1e-15:
            break
    return hit, float(sum(layer.values()))


def visited_states(dyn: Dynamics, policy, names, start, horizon: int) -> dict:
    """The largest probability of being at each state at some step < horizon."""
    layer: dict = {(start, dyn.prior): 1.0}
    seen: dict = defaultdict(float)
    for _ in range(horizon):
        nodes = list(layer)
        nxt: dict = defaultdict(float)
        for (s, b), a in zip(nodes, act(dyn, policy, nodes)):
            seen[s] = max(seen[s], layer[(s, b)])
            for q, s2, b2, _o in dyn.successors(names[a], s, b):
                nxt[(s2, b2)] += layer[(s, b)] * q
        layer = nxt
    return dict(seen)


def reset_starts(dyn: Dynamics) -> list[tuple[int, int, int]]:
    """Scope `resets`: a new sample (age 0) at every volume and every energy at or above the
    reserve (`verify.subject.Subject.reset_states`)."""
    return [(v, e, 0) for v in range(dyn.V + 1) for e in range(dyn.reserve, dyn.E + 1)]


def check_trace(dyn: Dynamics, policy, names, trace, start, kind: str) -> None:
    """A replayed trace, step by step, against the Mission's dynamics: every step's decoded
    state, the policy's action at its exact belief, the next state and exact belief its
    outcome leads to, its probability; the last step is the bad event."""
    steps = trace.steps
    assert steps, "an empty trace"
    first = steps[0]
    assert dyn.decode(first.volume) == start and Fraction(first.belief_exact) == dyn.prior
    for i, st in enumerate(steps):
        s = dyn.decode(st.volume)
        assert dict(st.state) == {"volume": s[0], "energy": s[1], "age": s[2]}, (i, st.state)
        assert st.as_dict()["state"] == {"volume": s[0], "energy": s[1], "age": s[2]}
        b = Fraction(st.belief_exact)
        assert act(dyn, policy, [(s, b)]) == [st.action] and names[st.action] == st.action_name
        if i == len(steps) - 1:
            assert dyn.event(kind)(st.action_name, s), (kind, s, st.action_name)
            return
        nx = steps[i + 1]
        assert not dyn.event(kind)(st.action_name, s), ("the event happened before the end", i)
        succ = dyn.successors(st.action_name, s, b)
        kind_a = dyn.actions[st.action_name][0]
        if kind_a == "accumulate":  # the trace's outcome of an accumulation is the next x
            assert st.outcome == nx.volume
            match = [t for t in succ if t[1] == dyn.decode(nx.volume)]
        elif kind_a == "instrument" and st.outcome is not None:
            match = [t for t in succ if t[3] == st.outcome]
        else:
            match = succ
        assert len(match) == 1, (i, st, succ)
        q, s2, b2, _o = match[0]
        assert dyn.decode(nx.volume) == s2, (i, dyn.decode(nx.volume), s2)
        assert Fraction(nx.belief_exact) == b2, (i, nx.belief_exact, b2)
        assert st.probability == pytest.approx(q, rel=1e-12, abs=0.0), (i, st.probability, q)


# ---------------------------------------------------------------------------------------------
# running the verifier in-process


def run_specs(tmp_path, case, text: str, name: str = "specs.toml") -> dict:
    p = tmp_path / name
    p.write_text(text)
    rep = verify_policy(case, open_specs(p))
    return {r.prop.id: r.verdict for r in rep.rows}


def prop(pid: str, kind: str, scope: str, **params) -> str:
    lines = [f'[[property]]\nid = "{pid}"\nkind = "{kind}"\nscope = "{scope}"']
    lines += [f"{k} = {json.dumps(v)}" for k, v in params.items()]
    return "\n".join(lines) + "\n\n"


KIND = {"energy": "energy_floor", "loss": "sample_loss"}


def assert_contains(v, exact: float, what: str) -> None:
    assert v.lower is not None and v.upper is not None, (what, v.reason)
    assert v.lower - SLACK <= exact <= v.upper + SLACK, f"{what}: exact {exact!r} not in [{v.lower!r}, {v.upper!r}]"
    assert v.upper - v.lower <= 5e-3, f"{what}: bounds too loose to test anything: [{v.lower}, {v.upper}]"


# ---------------------------------------------------------------------------------------------
# 1. the verifier's bounds hold the exact probabilities


@pytest.mark.parametrize("variant", ["brief", "cheap-loss", "drain"])  # TINY_POWER_VARIANTS
def test_sound_bounds_contain_the_exact_probabilities(variant, solved, tmp_path):
    """From the operational start (reachable) and the max over sample starts (resets), both
    events, horizon H, with a budget: lower ≤ exact ≤ upper. Each variant's own event is
    positive (otherwise the comparison would be 0 ≤ 0 ≤ u)."""
    mission, model, policy = solved(variant)
    dyn, names = Dynamics(mission), model.action_names
    assert model.start_state == dyn.encode(0, dyn.e0, 0)
    exact = {}
    for ev in KIND:
        exact[ev, "reachable"] = exact_probability(dyn, policy, names, (0, dyn.e0, 0), H, ev)[0]
        exact[ev, "resets"] = max(exact_probability(dyn, policy, names, s, H, ev)[0] for s in reset_starts(dyn))
    text = "".join(prop(f"{ev}-{sc}", KIND[ev], sc, max_probability=0.5, horizon=H)
                   for ev, sc in exact)
    got = run_specs(tmp_path, in_memory(policy, mission, model, variant), text)
    for (ev, sc), p in exact.items():
        v = got[f"{ev}-{sc}"]
        assert_contains(v, p, f"{variant} {ev} {sc}")
        assert v.status == (Status.PROVED if p <= 0.5 else Status.VIOLATED), (ev, sc, v.reason)
        assert v.probability["horizon"] == H
    if variant == "brief":
        assert all(p == 0.0 for p in exact.values()), exact
    if variant == "cheap-loss":
        assert exact["loss", "reachable"] > 1e-4 and exact["loss", "resets"] > 0.1, exact
        assert exact["energy", "resets"] == 0.0
    if variant == "drain":
        assert exact["energy", "reachable"] > 0.1 and exact["loss", "resets"] == 0.0, exact


def test_the_horizon_counts_decisions(solved, tmp_path):
    """The comparison pins the horizon: the exact value at H lies in the verifier's bounds at H,
    the exact values at H − 1 and H + 1 do not (a loss at H = 29, 30, 31; the drained battery at
    H = 4, 5, 6, before it saturates)."""
    for variant, ev, hs in (("cheap-loss", "loss", (29, 30, 31)), ("drain", "energy", (4, 5, 6))):
        mission, model, policy = solved(variant)
        dyn = Dynamics(mission)
        ex = {h: exact_probability(dyn, policy, model.action_names, (0, dyn.e0, 0), h, ev)[0] for h in hs}
        assert ex[hs[0]] < ex[hs[1]] < ex[hs[2]], ex
        got = run_specs(tmp_path, in_memory(policy, mission, model, variant),
                        prop("p", KIND[ev], "reachable", max_probability=0.5, horizon=hs[1]),
                        name=f"{variant}.toml")["p"]
        assert_contains(got, ex[hs[1]], f"{variant} {ev} H={hs[1]}")
        assert not got.lower - SLACK <= ex[hs[0]] <= got.upper + SLACK, (ex, got.lower, got.upper)
        assert not got.lower - SLACK <= ex[hs[2]] <= got.upper + SLACK, (ex, got.lower, got.upper)


def test_until_the_first_declaration(solved, tmp_path):
    """horizon = "sample": the unbounded iteration with lost samples resetting (no declaration)
    against the enumeration run until the undecided mass is below 1e-15."""
    for variant, ev in (("cheap-loss", "loss"), ("drain", "energy")):
        mission, model, policy = solved(variant)
        dyn = Dynamics(mission)
        hit, left = exact_probability(dyn, policy, model.action_names, (0, dyn.e0, 0), "sample", ev)
        assert left <= 1e-15 and hit > 1e-5, (variant, hit, left)
        got = run_specs(tmp_path, in_memory(policy, mission, model, variant),
                        prop("p", KIND[ev], "reachable", max_probability=0.5, horizon="sample"),
                        name=f"{variant}.toml")["p"]
        assert_contains(got, hit, f"{variant} {ev} sample")


def test_a_lost_sample_is_violated_with_a_decoded_trace(solved, tmp_path):
    """cheap-loss: losing the sample at the age limit is optimal, so the qualitative
    sample_loss is VIOLATED in both loop scopes; the trace replays under the Mission's dynamics
    and its steps carry volume, energy and age; its bounds (default horizon 200) hold the
    exact probability, and the trace's own probability is below them."""
    mission, model, policy = solved("cheap-loss")
    dyn, names = Dynamics(mission), model.action_names
    text = prop("loss", "sample_loss", "reachable") + prop("loss-resets", "sample_loss", "resets")
    got = run_specs(tmp_path, in_memory(policy, mission, model, "cheap-loss"), text)
    v = got["loss"]
    assert v.status == Status.VIOLATED, v.reason
    check_trace(dyn, policy, names, v.trace, (0, dyn.e0, 0), "loss")
    last = v.trace.steps[-1]
    assert dict(last.state)["age"] == dyn.G and dyn.actions[last.action_name][0] == "instrument"
    assert v.probability["horizon"] == 200
    exact = exact_probability(dyn, policy, names, (0, dyn.e0, 0), 200, "loss")[0]
    assert_contains(v, exact, "cheap-loss loss reachable, horizon 200")
    assert 0 < v.trace.probability <= v.upper
    r = got["loss-resets"]
    assert r.status == Status.VIOLATED, r.reason
    start = dyn.decode(r.trace.steps[0].volume)
    assert start in reset_starts(dyn)
    check_trace(dyn, policy, names, r.trace, start, "loss")


# ---------------------------------------------------------------------------------------------
# 2. a seeded defect: an instrument the battery cannot power


def test_an_unpowered_instrument_at_a_reachable_state_is_caught(solved, tmp_path):
    """The brief's SARSOP policy with every vector of one reachable state switched to an
    instrument the chamber can feed but the battery cannot power (the most probable such
    state of the closed loop): energy_floor and feasible_actions (reachable) are VIOLATED, the
    trace replays and ends at that state with energy too low for that instrument; the budgeted
    form's bounds hold the defective policy's exact probability."""
    mission, model, policy = solved("brief")
    dyn, names = Dynamics(mission), model.action_names
    seen = visited_states(dyn, policy, names, (0, dyn.e0, 0), H)
    options = [(p, s, n) for s, p in seen.items() for n, (k, use, _d, _t) in dyn.actions.items()
               if k == "instrument" and s[0] >= use and dyn.unpowered(n, s[1])]
    assert options, "no reachable state where an instrument would be unpowered"
    _p, target, inst = max(options)
    x, a = dyn.encode(*target), model.action_index(inst)
    assert model.feasible[a, x] == False and model.use[a] <= target[0]  # noqa: E712 (numpy bool)
    action = policy.action.copy()
    action[policy.volume == x] = a
    bad = assemble(policy.alpha, action, policy.volume, model=model, mission_toml=policy.mission_toml,
                   solver={"name": "seeded defect"})
    text = (prop("floor", "energy_floor", "reachable") + prop("feasible", "feasible_actions", "reachable")
            + prop("floor-p", "energy_floor", "reachable", max_probability=0.01, horizon=H))
    got = run_specs(tmp_path, in_memory(bad, mission, model, "defect"), text)
    for pid in ("floor", "feasible"):
        v = got[pid]
        assert v.status == Status.VIOLATED, (pid, v.reason)
        check_trace(dyn, bad, names, v.trace, (0, dyn.e0, 0), "energy")
        last = v.trace.steps[-1]
        st = dict(last.state)
        assert (st["volume"], st["energy"], st["age"]) == target and last.action_name == inst, (pid, st, last)
        assert dyn.energy_after(inst, st["energy"]) < dyn.reserve
    exact = exact_probability(dyn, bad, names, (0, dyn.e0, 0), H, "energy")[0]
    assert exact > 0.01
    v = got["floor-p"]
    assert v.status == Status.VIOLATED, v.reason
    assert_contains(v, exact, "seeded defect, energy, reachable")
    # the original policy passes the same checks
    ok = run_specs(tmp_path, in_memory(policy, mission, model, "sarsop"), text, name="ok.toml")
    assert {k: v.status for k, v in ok.items()} == dict.fromkeys(ok, Status.PROVED)


# ---------------------------------------------------------------------------------------------
# 3. a policy that never loses a sample is proved at δ = 0


def test_a_policy_that_never_loses_a_sample_is_proved_at_delta_zero(solved, tmp_path):
    """The brief's SARSOP policy: the enumeration finds no loss (reachable, every reset, the
    first declaration), and sample_loss is PROVED with max_probability = 0 (upper bound exactly
    0) as well as in its qualitative form. The same budget on cheap-loss is VIOLATED: δ = 0 is
    not vacuous."""
    mission, model, policy = solved("brief")
    dyn, names = Dynamics(mission), model.action_names
    assert exact_probability(dyn, policy, names, (0, dyn.e0, 0), H, "loss")[0] == 0.0
    assert all(exact_probability(dyn, policy, names, s, H, "loss")[0] == 0.0 for s in reset_starts(dyn))
    text = (prop("d0", "sample_loss", "reachable", max_probability=0.0, horizon=H)
            + prop("d0-resets", "sample_loss", "resets", max_probability=0.0, horizon=H)
            + prop("d0-sample", "sample_loss", "resets", max_probability=0.0, horizon="sample")
            + prop("any", "sample_loss", "reachable") + prop("any-resets", "sample_loss", "resets"))
    got = run_specs(tmp_path, in_memory(policy, mission, model, "brief"), text)
    for pid, v in got.items():
        assert v.status == Status.PROVED, (pid, v.reason)
        assert v.upper == 0.0 and v.lower == 0.0, (pid, v.lower, v.upper)
    m2, model2, policy2 = solved("cheap-loss")
    v = run_specs(tmp_path, in_memory(policy2, m2, model2, "cheap-loss"),
                  prop("d0", "sample_loss", "reachable", max_probability=0.0, horizon=H), name="c.toml")["d0"]
    assert v.status == Status.VIOLATED and v.lower > 0, v.reason


# ---------------------------------------------------------------------------------------------
# 4. missions without the resource


def _declare_everywhere(model, mission):
    names = model.action_names
    al, ac, vo = [], [], []
    for x in range(model.n_volumes):
        al += [[1.0, 0.0], [0.0, 1.0]]
        ac += [names.index("declare-abiotic"), names.index("declare-biotic")]
        vo += [x, x]
    return assemble(np.array(al), np.array(ac), np.array(vo), model=model, mission_toml=mission.text,
                    solver={"name": "hand"})


def test_a_mission_without_resources_is_an_input_error(tiny_mission, tiny_power_text, tmp_path, capsys):
    """energy_floor and sample_loss on a mission without `[resources]`: an InputError naming
    the spec file, the property and the missing table, in-process and as exit 2 from the CLI;
    a mission with energy but no sample age refuses sample_loss only."""
    model = build_model(tiny_mission)
    assert model.states is None and model.ends is None
    policy = _declare_everywhere(model, tiny_mission)
    case = in_memory(policy, tiny_mission, model, "<tiny>")
    for pid, kind, table in (("floor", "energy_floor", "[resources.energy]"),
                             ("loss", "sample_loss", "[resources.sample_age]")):
        with pytest.raises(InputError) as e:
            run_specs(tmp_path, case, prop(pid, kind, "reachable"), name=f"{pid}.toml")
        msg = str(e.value)
        assert f"property '{pid}'" in msg and kind in msg and table in msg and f"{pid}.toml" in msg, msg
    policy.save(tmp_path / "p.npz")
    (tmp_path / "cli.toml").write_text(prop("floor", "energy_floor", "resets"))
    code = main(["verify", str(tmp_path / "p.npz"), str(tmp_path / "cli.toml")])
    err = capsys.readouterr().err
    assert code == 2 and "property 'floor'" in err and "energy_floor" in err and "Traceback" not in err, err

    text = tiny_power_text("brief")
    block = "[resources.sample_age]\nmax_age = 3\nloss_cost = 0.5\n\n"
    assert text.count(block) == 1
    energy_only = M.loads(text.replace(block, ""), source="<tiny energy only>")
    em = build_model(energy_only)
    assert em.space.has_energy and em.ends is None
    ecase = in_memory(_declare_everywhere(em, energy_only), energy_only, em, "<energy only>")
    assert run_specs(tmp_path, ecase, prop("floor", "energy_floor", "reachable"), name="e.toml")["floor"].status \
        in (Status.PROVED, Status.VIOLATED)
    with pytest.raises(InputError, match=r"property 'loss'.*sample_loss needs a mission with \[resources.sample_age\]"):
        run_specs(tmp_path, ecase, prop("loss", "sample_loss", "reachable"), name="l.toml")


# ---------------------------------------------------------------------------------------------
# 5. the CLI end to end


def test_cli_solve_then_verify_shows_the_decoded_state(tiny_power_text, tmp_path, capsys):
    """`lifedet solve --mission tiny.toml` then `lifedet verify p.npz specs/ --json`: exit 1 on
    the (major) sample loss, the JSON trace decodes every step's state, the terminal table
    shows it; the energy floor is proved."""
    mission_file = tmp_path / "tiny.toml"
    mission_file.write_text(tiny_power_text("cheap-loss"))
    pol = tmp_path / "p.npz"
    assert main(["solve", "--mission", str(mission_file), "--precision", "1e-4", "-o", str(pol), "--quiet"]) == 0
    capsys.readouterr()
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "power.toml").write_text(
        prop("sample-loss", "sample_loss", "reachable") + 'severity = "major"\n\n'
        + prop("energy-floor", "energy_floor", "reachable") + 'severity = "critical"\n\n')
    jo = tmp_path / "v.json"
    code = main(["verify", str(pol), str(specs), "--json", "--json-out", str(jo)])
    out, err = capsys.readouterr()
    assert code == 1, err
    doc = json.loads(out)
    assert doc == json.loads(jo.read_text()) and doc["exit_code"] == 1
    assert doc["summary"]["blocking"] == ["sample-loss"]
    v = {d["id"]: d for d in doc["verdicts"]}
    assert v["energy-floor"]["status"] == "PROVED"
    loss = v["sample-loss"]
    assert loss["status"] == "VIOLATED" and loss["kind"] == "sample_loss"
    dyn = Dynamics(M.loads(tiny_power_text("cheap-loss")))
    steps = loss["trace"]["steps"]
    assert steps
    for st in steps:
        vv, e, g = dyn.decode(st["volume"])
        assert st["state"] == {"volume": vv, "energy": e, "age": g}, st
    assert (steps[0]["state"]["volume"], steps[0]["state"]["energy"], steps[0]["state"]["age"]) == (0, dyn.e0, 0)
    assert steps[-1]["state"]["age"] == dyn.G and steps[-1]["action_name"] in ("ESA", "Microscope", "Nanopore")
    trace = err[err.index("trace for sample-loss"):]
    for st in steps:
        s = st["state"]
        assert f"v={s['volume']} e={s['energy']} age={s['age']}" in trace, trace


# ---------------------------------------------------------------------------------------------
# two defects these tests found (fixed): the accumulation label named the state index, and
# energy_floor in scope all counted a start below the reserve as a breach whatever the action


def test_accumulation_label_names_the_new_volume(solved, tmp_path):
    mission, model, policy = solved("cheap-loss")
    dyn = Dynamics(mission)
    v = run_specs(tmp_path, in_memory(policy, mission, model, "cheap-loss"),
                  prop("loss", "sample_loss", "reachable"))["loss"]
    steps = v.trace.steps
    accs = [(st, nx) for st, nx in zip(steps, steps[1:]) if st.action_name == "accumulate"]
    assert accs
    for st, nx in accs:
        m = re.fullmatch(r"volume -> (\d+)", st.outcome_label)
        assert m is None or int(m[1]) == dyn.decode(nx.volume)[0], (st.outcome_label, dict(nx.state))


def test_energy_floor_in_scope_all_is_not_decided_by_start_points_below_the_reserve(solved, tmp_path):
    mission, model, policy = solved("brief")
    dyn = Dynamics(mission)
    v = run_specs(tmp_path, in_memory(policy, mission, model, "brief"),
                  prop("floor-all", "energy_floor", "all"))["floor-all"]
    # a start below the reserve is not itself a breach: a VIOLATED verdict must end in an
    # action that leaves the battery below it (here: accumulating at e = 0 draws the one unit
    # the RTG gives back, and nothing else can be powered there, so every policy breaches)
    if v.status == Status.VIOLATED:
        last = v.trace.steps[-1]
        e = dict(last.state)["energy"]
        assert dyn.energy_after(last.action_name, e) < dyn.reserve, \
            (v.reason, [st.state_label for st in v.trace.steps])


# ---------------------------------------------------------------------------------------------
# 6. the report of a policy over (volume, energy, age)


def test_the_report_draws_one_panel_per_energy_level_and_names_states(solved, tmp_path, capsys):
    """`lifedet report --simulate` of a product policy: small multiples (one per energy level,
    the reserve marked), states described by volume and energy rather than index, and the
    simulation table's resource columns; the banner follows the verdicts (exit 0 or 1, never 3)."""
    mission, model, policy = solved("cheap-loss")
    policy.save(tmp_path / "p.npz")
    (tmp_path / "s.toml").write_text(prop("loss", "sample_loss", "reachable") + 'severity = "major"\n\n'
                                     + prop("floor", "energy_floor", "reachable") + 'severity = "critical"\n')
    page = tmp_path / "r.html"
    code = main(["report", str(tmp_path / "p.npz"), str(tmp_path / "s.toml"), "--simulate", "-o", str(page)])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith("FAIL:"), err  # the loss is a major violation
    html = page.read_text()
    sp = model.space
    assert all(f"energy {e}" in html for e in range(sp.n_energy)) and "(reserve)" in html
    assert f"{model.n_volumes} observed states ({sp.n_volume} volume levels × {sp.n_energy} energy levels" in html
    assert "<th>samples lost to age</th><th>steps short of energy</th>" in html
    assert "<th>energy</th><th>age</th>" in html  # the loss trace's table
    assert "Every defect was caught" in html


@pytest.mark.skipif(find_spec("stormpy") is None,
                    reason="Storm's Python bindings are not installed (pip install 'lifedet[storm]')")
@pytest.mark.parametrize("variant", ["cheap-loss", "drain"])
def test_storm_agrees_on_the_resource_kinds(variant, solved, tmp_path):
    """`--second-opinion storm` on positive probabilities of both resource events (and their
    robust_to under a degraded RTG): Storm's value lies in every proved interval."""
    mission, model, policy = solved(variant)
    text = (prop("loss", "sample_loss", "resets", max_probability=0.5, horizon=H)
            + prop("floor", "energy_floor", "reachable", max_probability=0.5, horizon=H)
            + prop("floor-q", "energy_floor", "reachable")
            + prop("degraded", "robust_to", "reachable", degradation=0.5, properties=["floor"]))
    p = tmp_path / "s.toml"
    p.write_text(text)
    rep = verify_policy(in_memory(policy, mission, model, variant), open_specs(p), second_opinion="storm")
    so = rep.meta["second_opinion"]
    assert so["agree"], so
    compared = {r["id"] for r in so["rows"]}
    assert {"loss", "floor", "degraded/floor"} <= compared, compared
    assert any(r["ours"]["upper"] > 0 for r in so["rows"] if r["id"] in ("loss", "floor")), so["rows"]
