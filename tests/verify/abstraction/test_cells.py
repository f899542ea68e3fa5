"""Cells cut exactly at the policy's region breakpoints (verify.abstraction.cells) and the exact
log-odds comparisons under them (verify.arithmetic.compare_logit, logit_bracket)."""
from __future__ import annotations

import decimal
import math
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from lifedet.model import ActionKind
from lifedet.policy import open_policy
from verify.arithmetic import compare_logit, logit_bracket, sliver_witness
from verify.run import verify_policy
from verify.specs import open_specs

ROOT = Path(__file__).resolve().parents[3]
P0935 = ROOT / "reports" / "policies" / "orbilander-lambda-0.935.npz"


def _sign_by_exp(d: float, p: Fraction) -> int:
    """sign(d − logit(p)) the other way round: exp(d) against p / (1 − p), 300 digits."""
    with decimal.localcontext() as ctx:
        ctx.prec = 300
        e = decimal.Decimal(d).exp()
        r = decimal.Decimal(p.numerator) / decimal.Decimal(p.denominator - p.numerator)
        return (e > r) - (e < r)


beliefs = st.one_of(
    st.fractions(min_value=Fraction(1, 10 ** 12), max_value=1 - Fraction(1, 10 ** 12)),
    st.integers(1, 2 ** 62 - 1).map(lambda n: Fraction(n, 2 ** 62)),
    st.integers(-2 ** 40, 2 ** 40).filter(bool).map(lambda k: Fraction(1, 2) + Fraction(k, 2 ** 100)),
)


@given(beliefs)
def test_the_bracket_holds_the_real_logodds_between_adjacent_doubles(p):
    lo, hi = logit_bracket(p)
    assert hi == math.nextafter(lo, math.inf)
    assert _sign_by_exp(lo, p) == -1 == compare_logit(lo, p)
    assert _sign_by_exp(hi, p) == 1 == compare_logit(hi, p)
    below, above = sliver_witness(p, lo, -1), sliver_witness(p, hi, +1)
    assert below < p < above and compare_logit(lo, below) == -1 and compare_logit(hi, above) == 1


def test_one_half_is_the_only_exact_double_and_bad_input_is_refused():
    assert logit_bracket(Fraction(1, 2)) == (0.0, 0.0)
    assert compare_logit(0.0, Fraction(1, 2)) == 0 and compare_logit(1e-300, Fraction(1, 2)) == 1
    for bad in (Fraction(0), Fraction(1), Fraction(3, 2)):
        with pytest.raises(ValueError):
            logit_bracket(bad)


def test_the_float_logit_is_not_a_safe_cut():
    """Why the cells need the exact bracket: the float logit of a breakpoint (what the first
    version cut at) is often on the wrong side of the real one, by more than one double."""
    from lifedet.policy import AlphaVectorPolicy
    from verify.arithmetic import logit
    from verify.regions.exact import certify

    er = certify(AlphaVectorPolicy.load(P0935))
    pts = [q for v in er.volumes[90:] for q in v.points[1:-1]]
    outside = sum(1 for q in pts if not logit_bracket(q)[0] <= logit(q) <= logit_bracket(q)[1])
    assert outside > len(pts) // 4


def test_a_declaration_just_past_the_exact_breakpoint_is_not_proved_away(tmp_path):
    """Issue 18: at λ = 0.935 the real belief just above the exact breakpoint b* at volume 100
    is declared biotic and is wrong with probability → 1 − b*; at ε = 0.08548792410825287,
    which lies 1.8e-18 below that supremum, scope `all` was PROVED. It must not be."""
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify.regions.exact import certify

    policy = AlphaVectorPolicy.load(P0935)
    _, model = rebuild_model(policy)
    er = certify(policy)
    biotic = [a for a in range(model.n_actions)
              if model.kind[a] == ActionKind.DECLARE and model.declares[a] == 1][0]
    piece = next(p for p in er.pieces(100) if p.action == biotic and not p.is_point)
    sup = 1 - piece.lo  # the wrong-declaration probability as b ↓ b*
    eps = 0.08548792410825287
    assert Fraction(eps) < sup < Fraction(eps) + Fraction(1, 10 ** 17)
    spec = tmp_path / "mis.toml"
    spec.write_text(f"""[[property]]
id = "mis-all"
kind = "misclassification_bound"
scope = "all"
epsilon = {eps!r}
paired_with = "dw"

[[property]]
id = "dw"
kind = "declares_within"
steps = 200
probability = 0.5
""")
    rep = verify_policy(open_policy(P0935), open_specs(spec))
    v = next(r.verdict for r in rep.rows if r.prop.id == "mis-all")
    assert v.status.name in ("VIOLATED", "INCONCLUSIVE"), v.reason
    assert Fraction(v.upper) >= sup  # the bound holds the supremum
    assert "exact region breakpoint of volume 100" in v.reason
