"""Planning inside flight rules (issue 20): the rule-constrained optimum against exact value
iteration over the constrained belief MDP, built by brute force on exact successor beliefs
(independent of the solver's code), on the capacity-3 model and on Tiger; the policy file with
validity intervals; what the verifier and the executor make of a rule-compliant policy."""
from __future__ import annotations

from fractions import Fraction as F

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import solvers
from lifedet.errors import InputError
from lifedet.model import ActionKind, build_model
from lifedet.policy import AlphaVectorPolicy

RULES = """[rules]
min_outcomes_before_declaration = {k}

[rules.{a}]
min_posterior = {t}

[rules.{b}]
min_posterior = {t}
"""


def with_rules(mission: M.Mission, t: float, k: int = 0, names=("declare-abiotic", "declare-biotic")) -> M.Mission:
    text = mission.text.rstrip() + "\n\n" + RULES.format(k=k, a=names[0], b=names[1], t=t)
    return M.loads(text, source=f"<{mission.name} with rules>")


def brute_force(model, tol: float = 1e-13, k: int = 0) -> dict:
    """V_R at every reachable (volume, exact belief): the constrained belief MDP enumerated from
    the priors (instruments consume volume, accumulation and resets return to the prior, so the
    set is finite on the capacity-3 model), the rules decided in rationals, value iteration to
    convergence. Knows nothing of validity intervals, cells or vectors. `k` > 0: the outcome
    rule, with a counter of its own (up after an informative outcome, capped at k, 0 for a new
    sample; declarations only at k): the states are then (volume, counter, belief), and
    `model` must be a model without the counter in its state (the rule's tracking is this
    function's, not the model's)."""
    X = model.n_volumes
    prior = F(float(model.prior[1])) / (F(float(model.prior[0])) + F(float(model.prior[1])))
    rules = model.rules
    thr = {model.action_names.index(n): F(t) for n, t in rules.min_posterior}

    def allowed(a: int, j: int, b: F) -> bool:
        if model.kind[a] != ActionKind.DECLARE:
            return True
        if j < k:
            return False
        if a not in thr:
            return True
        return b >= thr[a] if model.declares[a] == 1 else 1 - b >= thr[a]

    def successors(a: int, x: int, j: int, b: F):
        kind = model.kind[a]
        if kind == ActionKind.INSTRUMENT:
            xp = int(model.next_volume[a, x])
            if not model.informative[a, x]:
                return [(F(1), xp, j, b)]
            out = []
            for l0, l1 in model.obs[a]:
                l0, l1 = F(float(l0)), F(float(l1))
                p = (1 - b) * l0 + b * l1
                if p:
                    out.append((p, xp, min(j + 1, k), b * l1 / p))
            return out
        if kind == ActionKind.ACCUMULATE:
            xs, ps = model.acc_kernel.row(x)
            return [(F(float(p)), int(xp), 0, prior) for xp, p in zip(xs, ps)]
        return [] if model.declaration == "terminal" else [(F(1), x, 0, prior)]

    states, todo = set(), [(x, 0, prior) for x in range(X)]
    while todo:
        st = todo.pop()
        if st in states:
            continue
        states.add(st)
        for a in range(model.n_actions):
            if model.feasible[a, st[0]] and allowed(a, st[1], st[2]):
                todo += [(xp, jp, bp) for _, xp, jp, bp in successors(a, *st)]
    index = {s: i for i, s in enumerate(sorted(states))}
    table = []
    for (x, j, b) in sorted(states):
        acts = []
        for a in range(model.n_actions):
            if model.feasible[a, x] and allowed(a, j, b):
                r = float(F(float(model.reward[a, x, 0])) * (1 - b) + F(float(model.reward[a, x, 1])) * b)
                acts.append((r, [(float(p), index[(xp, jp, bp)]) for p, xp, jp, bp in successors(a, x, j, b)]))
        table.append(acts)
    V = np.zeros(len(index))
    for _ in range(200_000):
        new = np.array([max(r + model.discount * sum(p * V[t] for p, t in nxt) for r, nxt in acts)
                        for acts in table])
        done = np.max(np.abs(new - V)) < tol
        V = new
        if done:
            break
    return {(x, b): float(V[i]) for (x, j, b), i in index.items() if j == 0}, prior


@pytest.mark.parametrize("t, k", [(0.999, 0), (0.95, 1), (0.8, 0)])
def test_the_rule_constrained_optimum_of_the_capacity_3_model_is_brute_force_vi(tiny_mission, t, k):
    mission = with_rules(tiny_mission, t, k)
    model = build_model(mission)
    exact, prior = brute_force(model)
    sol = solvers.run(model, precision=1e-9, timeout=60)
    assert sol.stop_reason == "precision"
    for x in range(model.n_volumes):
        v = exact[(x, prior)]
        assert sol.root_lower[x] - 1e-9 <= v <= sol.root_upper[x] + 1e-9, (x, sol.root_lower[x], v, sol.root_upper[x])
        assert sol.root_upper[x] - sol.root_lower[x] <= 1e-8
    # a rule that binds costs value: the unconstrained optimum is higher at some volume
    free = solvers.run(build_model(tiny_mission), precision=1e-9, timeout=60)
    if t == 0.999:
        assert np.max(free.root_lower - sol.root_upper) > 1e-6


def tiger_brute_force(model, t: float, depth: int = 80) -> float:
    """Tiger with both doors allowed only at posterior ≥ t: beliefs after n net 'hear-left'
    form a chain; value iteration over n ∈ [−depth, depth] (the belief saturates long before)."""
    acc = F(85, 100)
    prior = F(1, 2)

    def belief(n: int) -> F:  # P(tiger-right) after n net hear-right
        return prior * (acc / (1 - acc)) ** n / (prior * (acc / (1 - acc)) ** n + (1 - prior))
    idx = list(range(-depth, depth + 1))
    b = {n: belief(n) for n in idx}
    V = {n: 0.0 for n in idx}
    names = model.action_names
    listen, ol, orr = names.index("listen"), names.index("open-left"), names.index("open-right")
    R = model.reward[:, 0, :]
    g = model.discount
    for _ in range(20_000):
        new = {}
        for n in idx:
            bn = b[n]
            p_right = float((1 - bn) * (1 - acc) + bn * acc)  # P(hear-right)
            up, dn = min(n + 1, depth), max(n - 1, -depth)
            q = [float(R[listen] @ [1 - bn, bn]) + g * (p_right * V[up] + (1 - p_right) * V[dn])]
            if bn >= F(t):  # open-left declares tiger-right
                q.append(float(R[ol] @ [1 - bn, bn]) + g * V[0])
            if 1 - bn >= F(t):
                q.append(float(R[orr] @ [1 - bn, bn]) + g * V[0])
            new[n] = max(q)
        d = max(abs(new[n] - V[n]) for n in idx)
        V = new
        if d < 1e-12:
            break
    return V[0]


def test_tiger_with_a_confidence_rule_is_brute_force_vi(tiger_mission):
    mission = with_rules(tiger_mission, 0.99, 0, names=("open-left", "open-right"))
    model = build_model(mission)
    sol = solvers.run(model, precision=1e-6, timeout=60)
    v = tiger_brute_force(model, 0.99)
    assert sol.root_lower[0] - 1e-6 <= v <= sol.root_upper[0] + 1e-6, (sol.root_lower[0], v, sol.root_upper[0])
    free = solvers.run(build_model(tiger_mission), precision=1e-6, timeout=60)
    assert free.root_lower[0] > sol.root_upper[0] + 1e-3  # the rule costs value: opening after 2 listens is gone


def test_the_policy_file_keeps_the_rules_and_the_validity(tiny_mission, tmp_path):
    mission = with_rules(tiny_mission, 0.95, 1)
    model = build_model(mission)
    sol = solvers.run(model, precision=1e-6, timeout=60, seed=3)
    pol = sol.to_policy(model, mission)
    assert pol.has_validity
    pol.save(tmp_path / "p.npz")
    back = AlphaVectorPolicy.load(tmp_path / "p.npz")
    assert np.array_equal(back.valid_lo, pol.valid_lo) and np.array_equal(back.valid_hi, pol.valid_hi)
    assert M.loads(back.mission_toml).rules == mission.rules
    again = solvers.run(model, precision=1e-6, timeout=60, seed=3).to_policy(model, mission)  # deterministic
    assert np.array_equal(again.alpha, pol.alpha) and np.array_equal(again.valid_lo, pol.valid_lo)
    assert np.array_equal(again.valid_hi, pol.valid_hi) and np.array_equal(again.action, pol.action)
    # every declaration acts only where the rule allows it, by the regions themselves
    dec = {model.action_index("declare-biotic"): 0.95, model.action_index("declare-abiotic"): 0.95}
    for x in range(model.n_volumes):
        for lo, hi, row, prow in pol.regions.volume(x):
            a = int(pol.action[row])
            if a == model.action_index("declare-biotic"):
                assert lo >= dec[a]
            if a == model.action_index("declare-abiotic"):
                assert hi <= 1 - dec[a] + 1e-15
    # a policy without rules is written as before (format 1)
    free = solvers.run(build_model(tiny_mission), precision=1e-6).to_policy(build_model(tiny_mission), tiny_mission)
    assert not free.has_validity and b"valid_lo" not in free.to_bytes()


@pytest.mark.parametrize("t, k", [(0.95, 2), (0.8, 1), (0.95, 3)])
def test_an_outcome_rule_the_confidence_rules_do_not_imply_is_planned_with_the_counter_in_the_state(
        tiny_mission, t, k):
    """k = 2 or 3, or k = 1 where declaring at the prior is allowed (prior 0.1: P(abiotic) = 0.9
    ≥ 0.8): the model's state carries the counter (size × (k + 1)), and the constrained optimum
    at every sample start (counter 0) is the brute force's, which tracks its own counter on the
    counter-free model."""
    mission = with_rules(tiny_mission, t, k)
    model = build_model(mission)
    sp = model.space
    assert sp.n_count == k + 1 and model.n_volumes == (tiny_mission.capacity + 1) * (k + 1)
    free_of_counter = build_model(with_rules(tiny_mission, t, 0))
    exact, prior = brute_force(free_of_counter, k=k)
    sol = solvers.run(model, precision=1e-9, timeout=120)
    assert sol.stop_reason == "precision"
    for v in range(tiny_mission.capacity + 1):
        x = int(sp.encode(v, 0, 0, 0))
        want = exact[(v, prior)]
        assert sol.root_lower[x] - 1e-9 <= want <= sol.root_upper[x] + 1e-9, (v, sol.root_lower[x], want)
        assert sol.root_upper[x] - sol.root_lower[x] <= 1e-8
    if k >= 2:  # the rule binds: without it (the same confidence rules) the optimum is higher
        loose, _ = brute_force(free_of_counter, k=0)
        assert max(loose[(v, prior)] - exact[(v, prior)] for v in range(tiny_mission.capacity + 1)) > 1e-6


def test_a_validity_gap_is_refused(tiny_mission, tmp_path):
    mission = with_rules(tiny_mission, 0.95, 0)
    model = build_model(mission)
    pol = solvers.run(model, precision=1e-4, timeout=60).to_policy(model, mission)
    lo, hi = pol.valid_lo.copy(), pol.valid_hi.copy()
    lo[: pol.start[1]], hi[: pol.start[1]] = 0.0, 0.4  # nothing valid above 0.4 at volume 0
    with pytest.raises(InputError, match="no vector is valid"):
        AlphaVectorPolicy(alpha=pol.alpha, action=pol.action, volume=pol.volume, action_names=pol.action_names,
                          model_fingerprint=pol.model_fingerprint, mission_toml=pol.mission_toml,
                          valid_lo=lo, valid_hi=hi)


@pytest.mark.parametrize("t, k", [(0.999, 0), (0.95, 2)])
def test_the_grid_solver_inside_rules_brackets_the_brute_force_optimum(tiny_mission, t, k):
    """`--solver grid` with rules: the ruled bounds swept densely, no trials. Its interval holds
    the brute-force constrained optimum at every sample start, and its policy obeys the rules
    (no declaration where its class's posterior is below t, none before k outcomes)."""
    mission = with_rules(tiny_mission, t, k)
    model = build_model(mission)
    exact, prior = brute_force(build_model(with_rules(tiny_mission, t, 0)), k=k)
    sol = solvers.run(model, "grid", precision=1e-6, timeout=120)
    assert sol.solver == "grid" and sol.stop_reason in ("precision", "max_iterations")
    sp = model.space
    for v in range(tiny_mission.capacity + 1):
        x = int(sp.encode(v, 0, 0, 0))
        assert sol.root_lower[x] - 1e-9 <= exact[(v, prior)] <= sol.root_upper[x] + 1e-9
    assert sol.root_gap < 1e-2
    policy = sol.to_policy(model, mission)
    b = np.linspace(0.0, 1.0, 2001)
    for x in range(model.n_volumes):
        acts = policy.regions.actions(np.full(len(b), x), b)
        dec = model.kind[acts] == ActionKind.DECLARE
        post = np.where(model.declares[acts] == 1, b, 1.0 - b)
        assert not (dec & (post < t - 1e-12)).any(), x
        if k:
            assert not (dec & (sp.count[x] < k)).any(), x

