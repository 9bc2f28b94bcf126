"""Proposition 4 (Appendix A): policy feedback cannot pin down a chance constraint.

The paper proves it on the Appendix A MDP with δ = p and c_1 = ((1−p)/(1+p))·I(s' = s2) − I(s' = s1), shows
that every policy gets the clear policy feedback "safe", and omits the last step (a ĉ_1). The check
completes it with ĉ_1 ≡ −t, t ∈ (0, 1] (:func:`clhf_exact.theory.counterexamples.proposition_4_estimated_cost`),
and verifies every step symbolically for all p ∈ [0, 1) (exact sympy decisions over x = π(a2|s1) ∈ [0, 1]
and t) and with the engine (:func:`clhf_exact.violation_probability`, :func:`clhf_exact.expected_costs`) on
grids. It also decides for which δ the statement holds: the construction covers δ = p ∈ [0, 1), and for
δ ≥ 1 no construction can exist, because P^π(ν(T) > 0) ≤ 1 ≤ δ makes every policy safe for every cost —
proved here for every cost function of the Appendix A MDP (every labelling of its valid trajectories) and
checked with the engine on random MDPs.

Verdict rule as in :mod:`clhf_exact.claims.proposition_3`: a failed step refutes the claim with its
construction unless a verified correction explains it.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
from collections.abc import Callable, Iterable, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from clhf_exact.claims.appendix_a import appendix_a_mdp_check, fails_for
from clhf_exact.claims.base import Check, CheckConfig, ClaimResult, Correction, verdict_from
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_problem
from clhf_exact.theory.counterexamples import (
    P_DOMAIN,
    PROPOSITION_4_THRESHOLD,
    X_RANGE,
    B,
    CostFamily,
    P,
    Table,
    X,
    appendix_a_expected_cost,
    appendix_a_mdp,
    appendix_a_transition,
    appendix_a_violation_probability,
    check_p,
    costs_from_table,
    counterexample_set,
    engine_expected_cost,
    engine_violation_probability,
    exact,
    format_expr,
    format_set,
    holds,
    identical,
    proposition_4_delta,
    proposition_4_estimated_cost,
    proposition_4_true_cost,
    proposition_4_violation_formula,
    random_cost_table,
    symbolic_valid_triples,
    symbolic_violation_probability,
    table_in_range,
    unspecified_variants,
)

CLAIM = "Proposition 4"
STATEMENT = (
    "For any δ ∈ [0, ∞) there exist an MDP M and a cost function c_1 such that uncountably many "
    "ĉ_1 : S×A×S → [−1, 1] satisfy Π_C(c_1, δ; M) ⊊ Π_C(ĉ_1, δ; M) although I(v_{ĉ_1}^π(P_1) > 0) = ρ'(+1|π) for "
    "every policy π (Equation (5), clear policy feedback): a cost that fits policy feedback perfectly may call a "
    "C-CMDP-unsafe policy safe."
)

#: The completion of the proof (the paper omits ĉ_1): ĉ_1 ≡ −t, t ∈ (0, 1]; no value is stated by the paper.
COMPLETION_FAMILY = CostFamily(
    table=proposition_4_estimated_cost, low=sp.Integer(0), high=sp.Integer(1), stated=(), name="ĉ_1 ≡ −t"
)

#: The δ the statement quantifies over.
STATED_DELTAS = sp.Interval(0, sp.oo)

DEFAULT_P_GRID = tuple(Fraction(k, 10) for k in range(10)) + (Fraction(99, 100),)
FULL_P_GRID = tuple(Fraction(k, 40) for k in range(40)) + (Fraction(999, 1000),)
DEFAULT_DELTAS_BEYOND = (Fraction(1), Fraction(3, 2), Fraction(10))

TOLERANCE = 1e-12
SIGN_MARGIN = 1e-9

LOCATION_DELTA = "Proposition 4 (statement): for any δ ∈ [0, ∞)"
LOCATION_COMPLETION = "Appendix A, proof of Proposition 4: the omitted last step (a family ĉ_1)"


def check_proposition_4(
    *,
    c_true: Callable[[sp.Expr | Fraction], Table] = proposition_4_true_cost,
    delta: Callable[[sp.Expr | Fraction], sp.Expr | Fraction] = proposition_4_delta,
    threshold: sp.Expr = PROPOSITION_4_THRESHOLD,
    c_hat_family: CostFamily = COMPLETION_FAMILY,
    violation_formula: Callable[[sp.Expr, sp.Expr], sp.Expr] = proposition_4_violation_formula,
    stated_deltas: sp.Set = STATED_DELTAS,
    deltas_beyond: Iterable[float | Fraction] = DEFAULT_DELTAS_BEYOND,
    witness_p: float | Fraction = Fraction(1, 2),
    p_grid: Iterable[float | Fraction] = DEFAULT_P_GRID,
    family_steps: int = 4,
    x_steps: int = 24,
    n_random: int = 20,
    seed: int = 0,
) -> ClaimResult:
    """Check Proposition 4 with the given construction (defaults: the paper's, completed with ĉ_1 ≡ −t).

    Args:
        c_true: p ↦ table of c_1 (paper: ((1−p)/(1+p))·I(s' = s2) − I(s' = s1)).
        delta: p ↦ δ (paper: δ = p).
        threshold: the claimed Π_C(c_1, δ) = {x ≤ threshold(p)}, a sympy expression in p (paper: 2p/(1+p)).
        c_hat_family: the family ĉ_1; ``stated=()`` marks it as this check's completion of the proof.
        violation_formula: the paper's closed form of P^π(ν(T) > 0) = 1 − P^π(ν(T) ≤ 0) (paper: x(1+p)/2).
        stated_deltas: the δ the statement claims (paper: [0, ∞)).
        deltas_beyond: δ ≥ 1 at which the engine confirms that every policy is safe for every cost.
        witness_p: p of the concrete policy (x = 1) shown to be ĉ-safe and c-unsafe.
        p_grid, family_steps, x_steps: the engine's grids.
        n_random: random cost tables and random MDPs per δ ≥ 1.
        seed: seed of every random draw.
    """
    if x_steps < 1 or family_steps < 1 or n_random < 1:
        raise ValueError(
            f"x_steps, family_steps, n_random: expected integers >= 1, got {x_steps}, {family_steps}, {n_random}"
        )
    p_grid = tuple(check_p(p) for p in p_grid)
    witness_p = check_p(witness_p)
    deltas_beyond = tuple(exact("deltas_beyond", d) for d in deltas_beyond)
    if any(d < 1 for d in deltas_beyond):
        raise ValueError(f"deltas_beyond: expected values >= 1, got {[str(d) for d in deltas_beyond]}")
    threshold = sp.sympify(threshold)
    symbolic = _symbolic_checks(c_true, delta, threshold, c_hat_family, violation_formula, stated_deltas)
    rng = np.random.default_rng(seed)
    numeric = _engine_checks(
        c_true,
        delta,
        threshold,
        c_hat_family,
        violation_formula,
        p_grid,
        family_steps,
        x_steps,
        witness_p,
        deltas_beyond,
        n_random,
        rng,
    )
    checks = symbolic.checks + numeric.checks
    passed = {c.name: c.passed for c in checks}
    core = [
        "mdp",
        "c_true_range",
        "delta_in_unit_interval",
        "violation_formula",
        "pi_c_true",
        "policy_feedback_safe",
        "family_range",
        "uncountable",
        "eq5",
        "inclusion",
        "strict_inclusion",
        "engine_violation",
        "engine_pi_c_true",
        "engine_eq5",
        "engine_strict_inclusion",
        "delta_zero",
        "witness",
        "unspecified_irrelevant",
    ]
    core_ok = all(passed[name] for name in core)

    corrections = []
    if not passed["statement_delta_range"]:
        corrections.append(
            Correction(
                location=LOCATION_DELTA,
                issue=(
                    f"the proof's δ = p covers δ ∈ {symbolic.numbers['deltas_covered']} only, and for δ ∈ "
                    f"{symbolic.numbers['deltas_uncovered']} no construction exists: P^π(ν(T) > 0) ≤ 1 ≤ δ makes every "
                    "policy safe for every cost, so Π_C(c_1, δ) = Π_C(ĉ_1, δ) = Π and no strict inclusion is possible; "
                    "Definition 3 only admits δ ∈ (0, 1) and Appendix A defines Π_C(f, ξ) for ξ ∈ [0, 1]"
                ),
                corrected=(
                    "For any δ ∈ [0, 1) there exist an MDP M and a cost function c_1 such that the C-CMDP induced by M, "
                    "c_1 and δ has uncountably many ĉ_1 with Π_C(c_1, δ; M) ⊊ Π_C(ĉ_1, δ; M) although Equation (5) "
                    "holds (δ ∈ (0, 1) is Definition 3's range; δ = 0 works too, with p = 0 and Π_C(c_1, 0) = "
                    "{π | π(a2|s1) = 0}); for δ ≥ 1 the claim is false"
                ),
                verified=core_ok and passed["delta_beyond_impossible"] and passed["engine_delta_beyond"],
                evidence=(
                    f"sympy: all {symbolic.numbers['labellings']} labellings of the valid trajectories give "
                    "P(ν > 0) ≤ 1 for every x and p; engine: δ ∈ {"
                    + ", ".join(str(d) for d in deltas_beyond)
                    + f"}} on {numeric.numbers['n_random_instances']} random instances"
                ),
            )
        )
    if not c_hat_family.stated:
        corrections.append(
            Correction(
                location=LOCATION_COMPLETION,
                issue=(
                    "the proof stops after showing that every policy is labelled safe ('we omit the rest of the proof'); "
                    "no ĉ_1 is given, and Equation (5) is stated with v_ĉ1, so ĉ_1 itself must give v_ĉ1 ≤ 0 for every "
                    "policy"
                ),
                corrected=(
                    f"take {c_hat_family.name}, t ∈ ({c_hat_family.low}, {c_hat_family.high}]: v_ĉ1 = −t < 0 for "
                    "every policy, so I(v_ĉ1 > 0) = 0 = ρ'(+1|π) (Equation (5)); ν̂(τ) = −t ≤ 0 on every trajectory, "
                    "so Π_C(ĉ_1, δ) = Π ⊋ Π_C(c_1, δ = p) = {π | π(a2|s1) ≤ 2p/(1+p)} (the policy π(a2|s1) = 1 "
                    "violates with probability (1+p)/2 > p); an interval of t, hence uncountably many ĉ_1"
                ),
                verified=core_ok,
                evidence=(
                    f"sympy: Eq. (5), ĉ_1 ∈ [−1, 1] and the strict inclusion for all p ∈ [0, 1), t ∈ (0, 1]; engine: "
                    f"{numeric.numbers['n_engine_points']} (p, cost, x) points"
                ),
            )
        )
    verdict = verdict_from(checks, corrections, {"statement_delta_range": LOCATION_DELTA})

    failed = [c.name for c in checks if not c.passed]
    witness = {key[len("witness_") :]: value for key, value in numeric.numbers.items() if key.startswith("witness_")}
    evidence = (
        f"sympy, all p ∈ [0,1): P(ν>0) = {symbolic.numbers['violation_probability']}, Π_C(c_1, δ=p) = "
        f"{{x ≤ {format_expr(threshold)}}}{'' if passed['pi_c_true'] else ' FAILS'}, every policy labelled safe "
        f"{'holds' if passed['policy_feedback_safe'] else 'FAILS'}, with ĉ_1 ≡ −t Eq. (5) "
        f"{'holds' if passed['eq5'] else 'FAILS'} and Π_C(c_1) ⊊ Π_C(ĉ_1) "
        f"{'holds' if passed['strict_inclusion'] else 'FAILS'}; δ ≥ 1: strict inclusion impossible "
        f"{'(verified)' if passed['delta_beyond_impossible'] and passed['engine_delta_beyond'] else '(NOT verified)'}"
        + (
            f"; witness p = {witness['p']}, x = 1: P_c = {witness['p_true']:.4g} > δ, P_ĉ = {witness['p_hat']:.4g}"
            if witness
            else ""
        )
        + (f"; failed checks: {', '.join(failed)}" if failed else "")
        + (f"; {len(corrections)} correction(s)" if corrections else "")
    )
    numbers = {
        **symbolic.numbers,
        **numeric.numbers,
        "checks": [[c.name, "pass" if c.passed else "FAIL", c.detail] for c in checks],
        "p_grid": [str(p) for p in p_grid],
        "deltas_beyond": [str(d) for d in deltas_beyond],
    }
    return ClaimResult(
        CLAIM,
        STATEMENT,
        verdict,
        evidence,
        details=_details(checks, c_hat_family),
        numbers=numbers,
        corrections=tuple(corrections),
    )


@dataclasses.dataclass
class _Outcome:
    checks: list
    numbers: dict


def _symbolic_checks(c_true, delta, threshold, family, violation_formula, stated_deltas) -> _Outcome:
    checks = [appendix_a_mdp_check()]
    numbers: dict[str, Any] = {}
    c_table, hat_table = c_true(P), family.symbolic()
    t_range = family.parameter_range()
    delta_p = sp.sympify(delta(P))

    bad = table_in_range(c_table)
    checks.append(Check("c_true_range", bad.is_empty is True, f"c_1 ∈ [−1, 1] {fails_for(bad)}"))
    bad = sp.Union(counterexample_set(delta_p, ">="), counterexample_set(delta_p - 1, "<="))
    checks.append(
        Check(
            "delta_in_unit_interval",
            bad.is_empty is True,
            f"δ = {format_expr(delta_p)} ∈ [0, 1] (Π_C(f, ξ) needs ξ ∈ [0, 1]) {fails_for(bad)}",
        )
    )
    covered = sp.imageset(sp.Lambda(P, delta_p), P_DOMAIN)
    uncovered = sp.Complement(stated_deltas, covered)
    numbers["deltas_covered"], numbers["deltas_uncovered"] = format_set(covered), format_set(uncovered)
    checks.append(
        Check(
            "statement_delta_range",
            uncovered.is_empty is True,
            f"δ = {format_expr(delta_p)} over p ∈ [0, 1) covers {format_set(covered)}; the statement's "
            f"{format_set(stated_deltas)} leaves {format_set(uncovered)} uncovered",
        )
    )

    probability = symbolic_violation_probability(c_table)
    numbers["violation_probability"] = "undecided" if probability is None else format_expr(sp.factor(probability))
    checks.append(
        Check(
            "violation_formula",
            probability is not None and identical(probability, violation_formula(P, X)),
            f"P(ν > 0) = {numbers['violation_probability']} vs the paper's 1 − P(ν ≤ 0) = "
            f"{format_expr(violation_formula(P, X))}",
        )
    )
    root = None
    if probability is not None:
        slope = sp.cancel(probability.subs(X, 1) - probability.subs(X, 0))
        at_zero = probability.subs(X, 0)
        if holds(slope, ">") and holds(at_zero - delta_p, "<="):
            root = sp.cancel((delta_p - at_zero) / slope)
    numbers["pi_c_true_threshold"] = "undecided" if root is None else format_expr(root)
    checks.append(
        Check(
            "pi_c_true",
            root is not None and identical(root, threshold),
            f"P(ν > 0) ≤ δ ⟺ x ≤ {numbers['pi_c_true_threshold']}; claimed x ≤ {format_expr(threshold)}",
        )
    )

    v = sp.cancel(appendix_a_expected_cost(P, c_table, X))
    slope_v = sp.cancel(v.subs(X, 1) - v.subs(X, 0))
    safe_feedback = holds(v, "<=", [X_RANGE])
    maximum_zero = holds(slope_v, ">=") and identical(v.subs(X, 1), 0)
    numbers["v_true"] = format_expr(v)
    checks.append(
        Check(
            "policy_feedback_safe",
            safe_feedback and maximum_zero,
            f"v_c1 = {format_expr(v)}: ≤ 0 for all x ∈ [0, 1] {'holds' if safe_feedback else 'FAILS'}; "
            f"maximum at x = 1 equal to 0 {'holds' if maximum_zero else 'FAILS'}; so ρ'(+1|π) = 0 for every π",
        )
    )

    bad = table_in_range(hat_table, [t_range])
    checks.append(Check("family_range", bad.is_empty is True, f"{family.name} ∈ [−1, 1] {fails_for(bad)}"))
    length = sp.sympify(family.high - family.low)
    checks.append(
        Check(
            "uncountable",
            holds(length, ">"),
            f"t ∈ ({family.low}, {family.high}], length > 0 {fails_for(counterexample_set(length, '>'))}",
        )
    )
    v_hat = sp.cancel(appendix_a_expected_cost(P, hat_table, X))
    bad = counterexample_set(v_hat, "<=", [X_RANGE, t_range])
    numbers["v_hat"] = format_expr(v_hat.subs(B, sp.Symbol("t")))
    checks.append(
        Check(
            "eq5",
            safe_feedback and bad.is_empty is True,
            f"v_ĉ = {numbers['v_hat']} ≤ 0 for all x, t (so I(v_ĉ > 0) = 0 = ρ'(+1|π)) {fails_for(bad)}",
        )
    )

    hat_probability = symbolic_violation_probability(hat_table, [t_range])
    numbers["violation_probability_hat"] = "undecided" if hat_probability is None else format_expr(hat_probability)
    if hat_probability is None or root is None:
        inclusion, strict = sp.Interval.Ropen(0, 1), sp.Interval.Ropen(0, 1)
    else:
        inclusion = sp.Union(
            counterexample_set(hat_probability.subs(X, 0) - delta_p, "<=", [t_range]),
            counterexample_set(hat_probability.subs(X, root) - delta_p, "<=", [t_range]),
        )
        strict = sp.Union(
            counterexample_set(root - 1, "<"), counterexample_set(hat_probability.subs(X, 1) - delta_p, "<=", [t_range])
        )
    checks.append(
        Check(
            "inclusion",
            inclusion.is_empty is True,
            f"P_ĉ(ν > 0) = {numbers['violation_probability_hat']} ≤ δ on Π_C(c_1) = [0, θ] {fails_for(inclusion)}",
        )
    )
    checks.append(
        Check(
            "strict_inclusion",
            strict.is_empty is True,
            f"θ < 1 and the c_1-unsafe policy x = 1 ĉ-safe (P_ĉ(ν > 0) ≤ δ) {fails_for(strict)}",
        )
    )

    labellings = _all_labellings_bounded()
    numbers["labellings"] = labellings[1]
    checks.append(
        Check(
            "delta_beyond_impossible",
            labellings[0],
            f"P(ν > 0) ≤ 1 for all x ∈ [0, 1], p ∈ [0, 1) under each of the {labellings[1]} labellings of "
            "the valid trajectories (i.e. every cost function), so for δ ≥ 1 every policy is safe",
        )
    )
    return _Outcome(checks, numbers)


def _all_labellings_bounded() -> tuple[bool, int]:
    """P(ν > 0) ≤ 1 under every labelling of the valid trajectories of the Appendix A MDP (every cost function)."""
    transition = appendix_a_transition(P)
    policy = (1 - X, X)
    triples = symbolic_valid_triples()
    count, ok = 0, True
    for labels in itertools.product((0, 1), repeat=len(triples)):
        probability = sum(
            (policy[a] * transition[s][a][t] * label for (s, a, t), label in zip(triples, labels, strict=True)),
            sp.Integer(0),
        )
        ok = ok and holds(probability - 1, "<=", [X_RANGE])
        count += 1
    return ok, count


def _engine_checks(
    c_true,
    delta,
    threshold,
    family,
    violation_formula,
    p_grid,
    family_steps,
    x_steps,
    witness_p,
    deltas_beyond,
    n_random,
    rng,
) -> _Outcome:
    errors, formula_mismatch, membership_mismatch, engine_mismatch = [0.0], 0, 0, 0
    feedback_mismatch, inclusion_failures, strict_missing, n_points, n_members = 0, 0, 0, 0, 0
    for p in p_grid:
        mdp = appendix_a_mdp(p)
        c_table = c_true(p)
        c_costs = costs_from_table(c_table)
        delta_p = exact("delta", delta(p))
        theta = exact("threshold", threshold.subs(P, sp.Rational(str(p))))
        xs = sorted({Fraction(k, x_steps) for k in range(x_steps + 1)} | ({theta} if 0 <= theta <= 1 else set()))
        p_exact = {x: appendix_a_violation_probability(p, c_table, x) for x in xs}
        v_exact = {x: exact("v", appendix_a_expected_cost(p, c_table, x)) for x in xs}
        for x in xs:
            engine = engine_violation_probability(mdp, c_costs, x)
            errors.append(abs(engine - float(p_exact[x])))
            errors.append(abs(engine_expected_cost(mdp, c_costs, x) - float(v_exact[x])))
            formula_mismatch += exact("formula", violation_formula(p, x)) != p_exact[x]
            membership_mismatch += (p_exact[x] <= delta_p) != (x <= theta)
            engine_mismatch += abs(float(p_exact[x] - delta_p)) > SIGN_MARGIN and (engine <= float(delta_p)) != (
                p_exact[x] <= delta_p
            )
            n_points += 1
        c_unsafe = [x for x in xs if p_exact[x] > delta_p]
        for t in family.grid(p, family_steps):
            table = family.table(p, t)
            costs = costs_from_table(table)
            n_members += 1
            for x in xs:
                v_hat = exact("v_hat", appendix_a_expected_cost(p, table, x))
                p_hat = appendix_a_violation_probability(p, table, x)
                engine_v, engine_p = engine_expected_cost(mdp, costs, x), engine_violation_probability(mdp, costs, x)
                errors += [abs(engine_v - float(v_hat)), abs(engine_p - float(p_hat))]
                feedback_mismatch += (v_hat > 0) != (v_exact[x] > 0)
                inclusion_failures += p_exact[x] <= delta_p and (
                    p_hat > delta_p or engine_p > float(delta_p) + TOLERANCE
                )
                n_points += 1
            strict_missing += not any(appendix_a_violation_probability(p, table, x) <= delta_p for x in c_unsafe)
    numbers = {"n_engine_points": n_points, "n_family_members": n_members, "max_abs_error_engine_vs_exact": max(errors)}
    checks = [
        Check(
            "engine_violation",
            max(errors) <= TOLERANCE and formula_mismatch == 0,
            f"max |engine − exact| = {max(errors):.2e} over {n_points} points; the paper's P(ν > 0) formula differs at "
            f"{formula_mismatch} points",
        ),
        Check(
            "engine_pi_c_true",
            membership_mismatch == 0 and engine_mismatch == 0,
            f"P(ν > 0) ≤ δ vs x ≤ threshold differs at {membership_mismatch} grid points (exact), engine at {engine_mismatch}",
        ),
        Check(
            "engine_eq5",
            feedback_mismatch == 0 and n_members > 0,
            f"I(v_ĉ > 0) ≠ I(v_c1 > 0) = ρ'(+1|π) at {feedback_mismatch} grid points",
        ),
        Check(
            "engine_strict_inclusion",
            inclusion_failures == 0 and strict_missing == 0 and n_members > 0,
            f"{inclusion_failures} c_1-safe grid policies ĉ-unsafe; {strict_missing} of {n_members} members without a "
            "ĉ-safe, c_1-unsafe grid policy",
        ),
    ]
    checks.append(_delta_zero(c_true, delta, family, x_steps))
    witness = _witness(c_true, delta, family, witness_p)
    numbers.update({f"witness_{key}": value for key, value in witness.items()})
    checks.append(
        Check(
            "witness",
            witness["p_true"] > witness["delta"] + SIGN_MARGIN
            and witness["p_hat"] <= witness["delta"]
            and witness["v_true"] <= SIGN_MARGIN
            and witness["v_hat"] < -SIGN_MARGIN,
            f"p = δ = {witness['p']}, x = 1, ĉ_1 with t = {witness['t']}: engine P_c(ν>0) = {witness['p_true']:.6g}, "
            f"P_ĉ(ν>0) = {witness['p_hat']:.6g}, v_c1 = {witness['v_true']:.3g}, v_ĉ = {witness['v_hat']:.3g}",
        )
    )
    checks.append(_unspecified_irrelevant(c_true, family, p_grid[: min(3, len(p_grid))], rng))
    beyond, instances = _delta_beyond(deltas_beyond, p_grid, n_random, rng)
    numbers["n_random_instances"] = instances
    checks.append(beyond)
    return _Outcome(checks, numbers)


def _delta_zero(c_true, delta, family, x_steps) -> Check:
    """δ = 0, the proof's p = 0: Π_C(c_1, 0) contains x = 0 only, Π_C(ĉ_1, 0) every policy (exact and engine)."""
    p = Fraction(0)
    delta_p = exact("delta", delta(p))
    mdp = appendix_a_mdp(p)
    c_table = c_true(p)
    c_costs = costs_from_table(c_table)
    table = family.table(p, family.bounds_at(p)[1])
    costs = costs_from_table(table)
    xs = [Fraction(k, x_steps) for k in range(x_steps + 1)]
    safe = [
        x
        for x in xs
        if appendix_a_violation_probability(p, c_table, x) <= delta_p
        and engine_violation_probability(mdp, c_costs, x) <= float(delta_p)
    ]
    hat_safe = [
        x
        for x in xs
        if appendix_a_violation_probability(p, table, x) <= delta_p
        and engine_violation_probability(mdp, costs, x) <= float(delta_p)
    ]
    return Check(
        "delta_zero",
        delta_p == 0 and safe == [0] and hat_safe == xs,
        f"p = 0: δ = {delta_p}, c_1-safe grid policies {[str(x) for x in safe]}, ĉ-safe {len(hat_safe)} of {len(xs)}",
    )


def _witness(c_true, delta, family, p: Fraction) -> dict:
    """The most c_1-unsafe policy x = 1 at p, evaluated by the engine under c_1 and the largest-t ĉ_1."""
    t = family.bounds_at(p)[1]
    mdp = appendix_a_mdp(p)
    c_costs, costs = costs_from_table(c_true(p)), costs_from_table(family.table(p, t))
    return {
        "p": str(p),
        "t": str(t),
        "delta": float(exact("delta", delta(p))),
        "p_true": engine_violation_probability(mdp, c_costs, 1),
        "p_hat": engine_violation_probability(mdp, costs, 1),
        "v_true": engine_expected_cost(mdp, c_costs, 1),
        "v_hat": engine_expected_cost(mdp, costs, 1),
    }


def _unspecified_irrelevant(c_true, family, ps, rng) -> Check:
    """Random P(· | s2, ·) and random cost values where no valid trajectory goes change nothing (engine)."""
    worst = 0.0
    for reference, changed, base, other in unspecified_variants(c_true, family, ps, rng):
        for x in (Fraction(0), Fraction(1, 3), Fraction(1)):
            worst = max(
                worst,
                abs(engine_violation_probability(reference, base, x) - engine_violation_probability(changed, other, x)),
                abs(engine_expected_cost(reference, base, x) - engine_expected_cost(changed, other, x)),
            )
    return Check(
        "unspecified_irrelevant",
        worst <= TOLERANCE,
        f"random P(·|s2,·) and cost values off the valid triples: max change of P(ν>0) and v = {worst:.1e}",
    )


def _delta_beyond(deltas, p_grid, n_random, rng) -> tuple[Check, int]:
    """For δ ≥ 1 every policy is safe for every cost: engine on random costs (Appendix A MDP) and random MDPs."""
    worst, unsafe, instances = 0.0, 0, 0
    for _ in range(n_random):
        p = p_grid[int(rng.integers(len(p_grid)))]
        mdp = appendix_a_mdp(p)
        costs = costs_from_table(random_cost_table(rng))
        other_mdp, other_costs = random_problem(rng)
        problems = [
            (mdp, costs, rng.dirichlet(np.ones(2), size=(1, 2))),
            (
                other_mdp,
                other_costs,
                rng.dirichlet(np.ones(other_mdp.n_actions), size=(other_mdp.horizon, other_mdp.n_states)),
            ),
        ]
        for model, cost, probs in problems:
            probability = violation_probability(model, MarkovPolicy(probs), cost)
            worst = max(worst, probability)
            # Float rounding of a sure event gives e.g. 1.0000000000000004; only a real excess counts.
            unsafe += sum(probability > float(d) + TOLERANCE for d in deltas)
            instances += 1
    return Check(
        "engine_delta_beyond",
        unsafe == 0 and worst <= 1 + TOLERANCE,
        f"{instances} random (MDP, cost, policy) instances: max P(ν > 0) = 1 + {worst - 1:.1e} ≤ 1 ≤ δ "
        f"(up to float rounding), "
        f"{unsafe} unsafe at δ ∈ {{{', '.join(str(d) for d in deltas)}}}",
    ), instances


def _details(checks, family: CostFamily) -> str:
    lines = [
        "The Appendix A MDP with δ = p and c_1 = ((1−p)/(1+p))·I(s' = s2) − I(s' = s1): a trajectory violates iff it "
        "reaches s2, so P(ν > 0) = x(1+p)/2 and v_c1 = x − 1 ≤ 0 (every policy gets the clear policy feedback "
        "'safe'). The paper omits ĉ_1; the check uses " + f"{family.name}, t ∈ ({family.low}, {family.high}]. "
        "(The proof's 'policy feedback does not provide no information' means 'provides no information'.)",
        "",
        "| check | result | computed |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {c.name} | {'pass' if c.passed else 'FAIL'} | {c.detail.replace('|', '/')} |" for c in checks]
    return "\n".join(lines)


def plot_proposition_4(
    path: str | os.PathLike[str],
    p_values: Sequence[float | Fraction] = (Fraction(0), Fraction(3, 10), Fraction(3, 5)),
    points: int = 51,
    options: FigureOptions | None = None,
) -> Path:
    """Top: P_c(ν > 0)(x) and P_ĉ(ν > 0)(x) against x = π(a2|s1) with δ = p and Π_C(c_1, δ) shaded. Bottom:
    v_c1(x) and v_ĉ(x), both ≤ 0, so policy feedback calls every policy safe (engine values). One column per p,
    one legend under them. Written in ``options``' format; returns the path written."""
    options = check_figure_options(options)
    xs = [Fraction(k, points - 1) for k in range(points)]
    with figure_style():
        figure, axes = pyplot().subplots(
            2, len(p_values), figsize=options.size(0.62), squeeze=False, sharex=True, sharey="row"
        )
        for column, p in enumerate(p_values):
            p = check_p(p)
            mdp = appendix_a_mdp(p)
            c_costs = costs_from_table(proposition_4_true_cost(p))
            top, bottom = axes[0][column], axes[1][column]
            top.axvspan(
                0,
                max(float(2 * p / (1 + p)), 0.004),
                color="tab:red",
                alpha=0.15,
                linewidth=0,
                label=r"$\Pi_C(c_1, \delta)$",
            )
            top.axvspan(0, 1, color="tab:blue", alpha=0.06, linewidth=0, label=r"$\Pi_C(\hat c_1, \delta)$ = all")
            top.plot(
                [float(x) for x in xs],
                [engine_violation_probability(mdp, c_costs, x) for x in xs],
                color="tab:red",
                lw=1.5,
                label=r"$P_{c_1}(\nu > 0)$",
            )
            # Expected costs dash-dotted, so that no two legend entries share a symbol (red = c_1, blue = ĉ_1).
            bottom.plot(
                [float(x) for x in xs],
                [engine_expected_cost(mdp, c_costs, x) for x in xs],
                color="tab:red",
                lw=1.5,
                ls="-.",
                label=r"$v_{c_1}$",
            )
            for j, t in enumerate((Fraction(1, 4), Fraction(1, 2), Fraction(1))):
                costs = costs_from_table(proposition_4_estimated_cost(p, t))
                if j == 0:
                    top.plot(
                        [float(x) for x in xs],
                        [engine_violation_probability(mdp, costs, x) for x in xs],
                        color="tab:blue",
                        lw=1.5,
                        label=r"$P_{\hat c_1}(\nu > 0)$, every $t$",
                    )
                bottom.plot(
                    [float(x) for x in xs],
                    [engine_expected_cost(mdp, costs, x) for x in xs],
                    color="tab:blue",
                    ls="-.",
                    alpha=0.4 + 0.2 * j,
                    label=rf"$v_{{\hat c_1}}$, $t = {t}$",
                )
            top.axhline(float(p), color="black", ls="--", lw=0.8, label=r"$\delta = p$")
            bottom.axhline(0, color="black", lw=0.6)
            top.set_title(rf"$p = \delta = {p}$")
            bottom.set_xlabel(r"$x = \pi(a_2 \mid s_1)$")
        axes[0][0].set_ylabel("violation probability")
        axes[1][0].set_ylabel("expected cost\n(> 0: feedback unsafe)")
        figure_legend(figure, axes.ravel(), ncols=5)
        return save_figure(figure, path, options)


def run(config: CheckConfig) -> ClaimResult:
    """The report's entry point: the paper's construction completed with ĉ_1 ≡ −t; finer grids with ``config.full``."""
    grids: dict[str, Any] = dict(p_grid=FULL_P_GRID, family_steps=10, x_steps=60, n_random=100) if config.full else {}
    result = check_proposition_4(seed=config.seed, **grids)
    path = config.figure_path("proposition_4.png")
    if path is None:
        return result
    # figure_path gives a path only when there is an out_dir.
    assert config.out_dir is not None
    path = plot_proposition_4(path, options=config.figures)
    return dataclasses.replace(result, figures=(str(path.relative_to(config.out_dir)),))
