"""The Appendix A constructions (Propositions 3 and 4): paper values, sympy identities, the engine, verdicts."""

from __future__ import annotations

import dataclasses
import json
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp

from clhf_exact.claims import proposition_3, proposition_4
from clhf_exact.claims.appendix_a import appendix_a_mdp_check
from clhf_exact.claims.base import Check, CheckConfig, Correction, verdict_from
from clhf_exact.theory import counterexamples as ce

P, X, B = ce.P, ce.X, ce.B
SMALL = dict(p_grid=(Fraction(0), Fraction(1, 10), Fraction(1, 2)), family_steps=1, x_steps=6)


# ---------------------------------------------------------------------------------------------- the MDP


def test_mdp_has_the_papers_dynamics():
    # Appendix A, proof of Prop. 3: P_1(s1) = 1, P(s1|s1,a1) = 1, P(s1|s1,a2) = (1−p)/2, P(s2|s1,a2) = (1+p)/2.
    mdp = ce.appendix_a_mdp(Fraction(1, 3))
    assert mdp.horizon == 1
    assert mdp.initial.tolist() == [1.0, 0.0]
    assert mdp.transition[ce.S1, ce.A1].tolist() == [1.0, 0.0]
    assert mdp.transition[ce.S1, ce.A2].tolist() == pytest.approx([1 / 3, 2 / 3], abs=1e-15)
    assert mdp.transition[ce.S2].tolist() == [[0.0, 1.0], [0.0, 1.0]]  # unspecified by the paper: absorbing
    assert appendix_a_mdp_check().passed


def test_policy_is_x():
    policy = ce.policy_from_x(Fraction(1, 4))
    assert policy.probs.shape == (1, 2, 2)
    assert policy.probs[0, ce.S1].tolist() == [0.75, 0.25]


@pytest.mark.parametrize("p", [1, Fraction(-1, 10), 1.5, float("nan"), "half"])
def test_bad_p_raises_value_error_naming_p(p):
    with pytest.raises(ValueError, match="p:"):
        ce.appendix_a_mdp(p)


def test_float_p_must_be_a_short_rational():
    assert ce.check_p(0.1) == Fraction(1, 10)
    with pytest.raises(ValueError, match="p:"):
        ce.check_p(0.1 + 1e-12)
    with pytest.raises(ValueError, match="x:"):
        ce.policy_from_x(1.5)


# ---------------------------------------------------------------------------------------------- costs


def test_cost_values_from_the_paper():
    # Prop. 3: c_1 = I(s'=s2) − ½ I(s'=s1); ĉ_1(s1,a2,s1) = −1, ĉ_1(s1,a2,s2) = b, and ĉ_1(s1,a1,s1) = −1 (implicit).
    c = ce.proposition_3_true_cost(Fraction(1, 3))
    assert (c[0][1][1], c[0][1][0], c[0][0][0]) == (1, Fraction(-1, 2), Fraction(-1, 2))
    c_hat = ce.proposition_3_estimated_cost(Fraction(1, 3), Fraction(2, 5))
    assert (c_hat[0][1][0], c_hat[0][1][1], c_hat[0][0][0]) == (-1, Fraction(2, 5), -1)
    # Prop. 4: c_1 = ((1−p)/(1+p)) I(s'=s2) − I(s'=s1), δ = p.
    c4 = ce.proposition_4_true_cost(Fraction(1, 3))
    assert (c4[0][1][1], c4[0][1][0]) == (Fraction(1, 2), -1)
    assert ce.proposition_4_delta(Fraction(1, 3)) == Fraction(1, 3)


def test_costs_are_exact_in_the_engine():
    costs = ce.costs_from_table(ce.proposition_4_true_cost(Fraction(1, 3)))
    assert costs.scale == 2
    assert costs.integer_values[0, 0, 1, 1] == 1


# ---------------------------------------------------------------------------------------------- sympy


def test_symbolic_values_match_the_paper():
    v = ce.appendix_a_expected_cost(P, ce.proposition_3_true_cost(P), X)
    assert ce.identical(v, 3 * (1 + P) / 4 * X - sp.Rational(1, 2))  # Prop. 3: v_c1 = (3(1+p)/4) x − 1/2
    v_hat = ce.appendix_a_expected_cost(P, ce.proposition_3_estimated_cost(P, B), X)
    assert ce.identical(v_hat, (1 + P) * (1 + B) / 2 * X - 1)  # Prop. 3: v_ĉ = ((1+p)(1+ĉ)/2) x − 1
    violation = ce.symbolic_violation_probability(ce.proposition_4_true_cost(P))
    assert ce.identical(violation, X * (1 + P) / 2)  # Prop. 4: P(ν ≤ 0) = 1 − x(1+p)/2
    assert ce.identical(ce.appendix_a_expected_cost(P, ce.proposition_4_true_cost(P), X), X - 1)  # max 0 at x = 1


def test_family_upper_end_exceeds_one_exactly_below_one_fifth():
    # (7 − 5p)/(5(1+p)) ≤ 1 ⟺ p ≥ 1/5.
    upper = (7 - 5 * P) / (5 * (1 + P))
    assert ce.counterexample_set(upper - 1, "<=") == sp.Interval.Ropen(0, sp.Rational(1, 5))
    assert ce.holds(sp.Rational(5, 6) - 2 / (3 * (1 + P)), ">")  # Π_E(c_1) ⊊ {x ≤ 5/6} for every p
    capped = ce.codomain_cap(proposition_3.PAPER_FAMILY)
    assert ce.identical(capped.high.subs(P, sp.Rational(1, 10)), 1)
    assert capped.bounds_at(Fraction(1, 2)) == (0, Fraction(3, 5))


def test_decision_procedure():
    assert ce.counterexample_set(P**2 - sp.Rational(1, 2), "<") == sp.Interval.Ropen(sp.sqrt(2) / 2, 1)
    assert ce.holds(X * P - 1, "<=", [ce.X_RANGE])
    assert not ce.holds(X * P - 1, "<", [ce.X_RANGE], domain=sp.Interval(0, 1))
    family = ce.ParameterRange(B, sp.Integer(0), sp.Integer(1), low_open=True)
    assert ce.holds(B, ">", [family])
    assert not ce.holds(B, ">", [ce.ParameterRange(B, sp.Integer(0), sp.Integer(1))])
    with pytest.raises(ValueError, match="affine"):
        ce.counterexample_set(X**2 - 1, "<=", [ce.X_RANGE])
    with pytest.raises(ValueError, match="relation"):
        ce.counterexample_set(P, "~")


def test_decision_procedure_agrees_with_exact_sampling():
    """The exact failure set of random rational functions, checked point by point at rational p."""
    rng = np.random.default_rng(7)
    samples = [sp.Rational(k, 41) for k in range(41)] + [sp.Rational(1, 3)]
    compare = {
        "<": lambda v: v < 0,
        "<=": lambda v: v <= 0,
        ">": lambda v: v > 0,
        ">=": lambda v: v >= 0,
        "==": lambda v: v == 0,
    }
    for _ in range(8):
        numerator = sum(sp.Rational(int(rng.integers(-6, 7)), int(rng.integers(1, 5))) * P**k for k in range(3))
        expr = numerator / (1 + P) + sp.Min(sp.Integer(0), P - sp.Rational(1, 3))
        values = {q: expr.subs(P, q) for q in samples}
        for relation, test in compare.items():
            failures = ce.counterexample_set(expr, relation)
            for q, value in values.items():
                assert (q in failures) == (not test(value)), (expr, relation, q)


def test_format_set():
    assert ce.format_set(sp.Interval(1, sp.oo)) == "[1, ∞)"
    assert ce.format_set(sp.S.EmptySet) == "∅"


# ---------------------------------------------------------------------------------------------- engine


@pytest.mark.parametrize("p", [Fraction(0), Fraction(1, 5), Fraction(7, 10)])
def test_engine_agrees_with_the_exact_formulas(p):
    mdp = ce.appendix_a_mdp(p)
    c3 = ce.costs_from_table(ce.proposition_3_true_cost(p))
    c4 = ce.costs_from_table(ce.proposition_4_true_cost(p))
    for x in (Fraction(0), Fraction(1, 3), Fraction(1)):
        assert ce.engine_expected_cost(mdp, c3, x) == pytest.approx(
            float(3 * (1 + p) / 4 * x - Fraction(1, 2)), abs=1e-15
        )
        assert ce.engine_violation_probability(mdp, c4, x) == pytest.approx(float(x * (1 + p) / 2), abs=1e-15)
        assert ce.appendix_a_violation_probability(p, ce.proposition_4_true_cost(p), x) == x * (1 + p) / 2


def test_equation_4_on_every_valid_trajectory():
    p = Fraction(1, 2)
    mdp = ce.appendix_a_mdp(p)
    labels = ce.engine_labels(mdp, ce.costs_from_table(ce.proposition_3_true_cost(p)))
    assert labels.tolist() == [False, False, True]  # unsafe iff s2 is reached
    for b in (Fraction(1, 100), Fraction(3, 5)):
        assert (ce.engine_labels(mdp, ce.costs_from_table(ce.proposition_3_estimated_cost(p, b))) == labels).all()


def test_unspecified_rows_of_s2_do_not_matter():
    p = Fraction(1, 3)
    costs = ce.costs_from_table(ce.proposition_3_true_cost(p))
    other = ce.appendix_a_mdp(p, s2_transition=[[0.5, 0.5], [1.0, 0.0]])
    assert ce.engine_expected_cost(ce.appendix_a_mdp(p), costs, Fraction(1, 2)) == ce.engine_expected_cost(
        other, costs, Fraction(1, 2)
    )
    with pytest.raises(ValueError, match="s2_transition"):
        ce.appendix_a_mdp(p, s2_transition=[0.5, 0.5])


def test_concrete_policy_safe_for_c_hat_unsafe_for_c_true():
    # Prop. 3 at p = 1/2, ĉ_1(s1,a2,s2) = 3/5 (the upper end), x = 3/4: v_c1 = 0.34375 > 0 ≥ v_ĉ = (6/5)(3/4) − 1.
    p, x = Fraction(1, 2), Fraction(3, 4)
    mdp = ce.appendix_a_mdp(p)
    assert ce.engine_expected_cost(mdp, ce.costs_from_table(ce.proposition_3_true_cost(p)), x) == pytest.approx(0.34375)
    assert ce.engine_expected_cost(
        mdp, ce.costs_from_table(ce.proposition_3_estimated_cost(p, Fraction(3, 5))), x
    ) == pytest.approx(-0.1)
    # Prop. 4 at p = δ = 1/2, x = 1: P_c(ν > 0) = 3/4 > δ while ĉ_1 ≡ −1 never violates.
    assert ce.engine_violation_probability(mdp, ce.costs_from_table(ce.proposition_4_true_cost(p)), 1) == 0.75
    assert ce.engine_violation_probability(mdp, ce.costs_from_table(ce.proposition_4_estimated_cost(p, 1)), 1) == 0.0


def test_affine_safe_end():
    assert ce.affine_safe_end(Fraction(-1, 2), Fraction(1, 2)) == Fraction(1, 2)
    assert ce.affine_safe_end(Fraction(-1), Fraction(-1, 2)) == 1
    assert ce.affine_safe_end(Fraction(1), Fraction(2)) is None


# ---------------------------------------------------------------------------------------------- verdicts


def test_verdict_rule():
    ok, bad = Check("a", True, ""), Check("b", False, "")
    fix = Correction("here", "", "", True, "")
    assert verdict_from([ok], [], {}) == "confirmed"
    assert verdict_from([ok, bad], [fix], {"b": "here"}) == "confirmed-with-correction"
    assert verdict_from([ok, bad], [fix], {}) == "refuted"
    assert verdict_from([ok, bad], [dataclasses.replace(fix, verified=False)], {"b": "here"}) == "refuted"


def test_proposition_3_is_confirmed_with_two_corrections(tmp_path):
    result = proposition_3.run(CheckConfig(out_dir=tmp_path))
    assert result.claim == proposition_3.CLAIM == "Proposition 3"
    assert result.verdict == "confirmed-with-correction"
    assert [c.location for c in result.corrections] == [proposition_3.LOCATION_RANGE, proposition_3.LOCATION_ENTRIES]
    assert all(c.verified for c in result.corrections)
    assert "[0, 1/5)" in result.corrections[0].issue
    assert "ĉ_1(s1,a1,s1) = -1" in result.corrections[1].corrected
    assert result.numbers["max_abs_error_engine_vs_exact"] < 1e-12
    assert result.figures == ("figures/proposition_3.png",)
    assert (tmp_path / "figures" / "proposition_3.png").stat().st_size > 0
    json.dumps(result.numbers)


def test_proposition_4_is_confirmed_with_two_corrections():
    result = proposition_4.check_proposition_4(**SMALL, n_random=3)
    assert result.claim == proposition_4.CLAIM == "Proposition 4"
    assert result.verdict == "confirmed-with-correction"
    assert [c.location for c in result.corrections] == [proposition_4.LOCATION_DELTA, proposition_4.LOCATION_COMPLETION]
    assert all(c.verified for c in result.corrections)
    assert "[1, ∞)" in result.corrections[0].issue
    assert result.numbers["pi_c_true_threshold"] == "2*p/(p + 1)"
    json.dumps(result.numbers)


def test_proposition_4_with_delta_range_corrected_keeps_only_the_completion():
    result = proposition_4.check_proposition_4(**SMALL, n_random=2, stated_deltas=ce.P_DOMAIN)
    assert result.verdict == "confirmed-with-correction"
    assert [c.location for c in result.corrections] == [proposition_4.LOCATION_COMPLETION]


def _c_hat_with_s1_a2_s1(value):
    def table(p, b):
        return ce.with_entry(ce.proposition_3_estimated_cost(p, b), (ce.S1, ce.A2, ce.S1), value)

    return dataclasses.replace(proposition_3.PAPER_FAMILY, table=table)


@pytest.mark.parametrize(
    "perturbation, failing",
    [
        (dict(c_hat_family=_c_hat_with_s1_a2_s1(Fraction(-1, 2))), "bound"),
        (dict(threshold=3 / (4 * (1 + P))), "pi_e_true"),
        (dict(c_true=lambda p: ce.next_state_cost(Fraction(-1, 4), 1)), "v_true_formula"),
        (dict(c_hat_family=dataclasses.replace(proposition_3.PAPER_FAMILY, low=sp.Rational(-1, 2))), "eq4"),
        (dict(bound_slope=Fraction(1)), "bound"),
    ],
    ids=["c_hat(s1,a2,s1)=-1/2", "threshold", "c_1 coefficient", "family below 0", "slope 1"],
)
def test_a_wrong_proposition_3_construction_is_refuted(perturbation, failing):
    result = proposition_3.check_proposition_3(**SMALL, **perturbation)
    assert result.verdict == "refuted"
    assert [name for name, status, _ in result.numbers["checks"] if status == "FAIL"].count(failing) == 1


@pytest.mark.parametrize(
    "perturbation, failing",
    [
        (dict(threshold=P / (1 + P)), "pi_c_true"),
        (dict(c_true=lambda p: ce.next_state_cost(-1, 1)), "policy_feedback_safe"),
        (
            dict(
                c_hat_family=dataclasses.replace(
                    proposition_4.COMPLETION_FAMILY, table=lambda p, t: ce.next_state_cost(t, t)
                )
            ),
            "eq5",
        ),
        (dict(delta=lambda p: p / 2), "pi_c_true"),
    ],
    ids=["threshold", "c_1 coefficient", "c_hat = +t", "delta = p/2"],
)
def test_a_wrong_proposition_4_construction_is_refuted(perturbation, failing):
    result = proposition_4.check_proposition_4(**SMALL, n_random=2, **perturbation)
    assert result.verdict == "refuted"
    assert failing in [name for name, status, _ in result.numbers["checks"] if status == "FAIL"]


def test_bad_check_arguments_raise():
    with pytest.raises(ValueError, match="x_steps"):
        proposition_3.check_proposition_3(x_steps=0)
    with pytest.raises(ValueError, match="deltas_beyond"):
        proposition_4.check_proposition_4(**SMALL, deltas_beyond=(Fraction(1, 2),))
