"""Proposition 3 (Appendix A): trajectory feedback cannot pin down an expected constraint.

The check follows the proof step by step on the Appendix A MDP (:mod:`clhf_exact.theory.counterexamples`), each
step twice: symbolically for every p ∈ [0, 1) (exact sympy identities and exact decisions of inequalities,
over x = π(a2 | s1) ∈ [0, 1] and the family parameter b = ĉ_1(s1, a2, s2)), and numerically on grids of p,
b and x with the engine (:func:`clhf_exact.expected_costs`, exact costs as Fractions, and the exact
violation test of :class:`clhf_exact.Costs` on every valid trajectory for Equation (4)).

Verdict: a failed step refutes the claim *with its construction* unless a verified correction explains it;
steps that fail only as the paper states them and hold once corrected give "confirmed-with-correction".
Every part of the construction is a parameter of :func:`check_proposition_3`, so a wrong threshold, cost
or family changes the verdict.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterable, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

from clhf_exact.claims.appendix_a import appendix_a_mdp_check, fails_for
from clhf_exact.claims.base import Check, CheckConfig, ClaimResult, Correction, verdict_from
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure
from clhf_exact.theory.counterexamples import (
    A2,
    PROPOSITION_3_THRESHOLD,
    S1,
    S2,
    X_RANGE,
    B,
    CostFamily,
    P,
    ParameterRange,
    Table,
    X,
    affine_safe_end,
    appendix_a_expected_cost,
    appendix_a_mdp,
    check_p,
    codomain_cap,
    costs_from_table,
    counterexample_set,
    engine_expected_cost,
    engine_labels,
    exact,
    format_expr,
    format_set,
    holds,
    identical,
    proposition_3_estimated_cost,
    proposition_3_estimated_value_formula,
    proposition_3_true_cost,
    proposition_3_value_formula,
    symbolic_labels,
    symbolic_valid_triples,
    table_in_range,
    triple_name,
    unspecified_variants,
    with_entry,
)

CLAIM = "Proposition 3"
STATEMENT = (
    "There exist an MDP M and a cost function c_1 such that uncountably many ĉ_1 : S×A×S → [−1, 1] satisfy "
    "Π_E(c_1; M) ⊊ Π_E(ĉ_1; M) although I(Σ_h ĉ_1(s_h, a_h, s_{h+1}) > 0) = ρ(+1|τ) for every valid trajectory τ "
    "(Equation (4), clear trajectory feedback): a cost that fits trajectory feedback perfectly may call an "
    "E-CMDP-unsafe policy safe."
)

#: The paper's family: ĉ_1(s1, a2, s1) = −1 and 0 < ĉ_1(s1, a2, s2) = b ≤ (7 − 5p)/(5(1 + p)).
PAPER_FAMILY = CostFamily(
    table=proposition_3_estimated_cost,
    low=sp.Integer(0),
    high=(7 - 5 * P) / (5 * (1 + P)),
    stated=((S1, A2, S1), (S1, A2, S2)),
    name="ĉ_1 = b·I(s' = s2) − I(s' = s1)",
)

DEFAULT_P_GRID = tuple(Fraction(k, 10) for k in range(10)) + (Fraction(1, 5) + Fraction(1, 100), Fraction(99, 100))
FULL_P_GRID = tuple(Fraction(k, 40) for k in range(40)) + (Fraction(999, 1000),)

#: Largest accepted |engine − exact| for a value computed in floating point from exact inputs.
TOLERANCE = 1e-12
#: Engine values within this of 0 are not used to decide a sign (the exact value decides it).
SIGN_MARGIN = 1e-9

LOCATION_RANGE = "Appendix A, proof of Proposition 3: the range 0 < ĉ_1(s1, a2, s2) ≤ (7 − 5p)/(5(1 + p))"
LOCATION_ENTRIES = "Appendix A, proof of Proposition 3: the values of ĉ_1 the family fixes"


def check_proposition_3(
    *,
    c_true: Callable[[sp.Expr | Fraction], Table] = proposition_3_true_cost,
    threshold: sp.Expr = PROPOSITION_3_THRESHOLD,
    c_hat_family: CostFamily = PAPER_FAMILY,
    v_true_formula: Callable[[sp.Expr, sp.Expr], sp.Expr] = proposition_3_value_formula,
    v_hat_formula: Callable[[sp.Expr, sp.Expr, sp.Expr], sp.Expr] = proposition_3_estimated_value_formula,
    bound_slope: float | Fraction = Fraction(6, 5),
    middle: float | Fraction = Fraction(5, 6),
    witness_p: float | Fraction = Fraction(1, 2),
    p_grid: Iterable[float | Fraction] = DEFAULT_P_GRID,
    family_steps: int = 4,
    x_steps: int = 24,
    seed: int = 0,
) -> ClaimResult:
    """Check Proposition 3 with the given construction (defaults: the paper's).

    Args:
        c_true: p ↦ table of c_1 (the paper's c_1 = I(s' = s2) − ½ I(s' = s1)).
        threshold: the claimed Π_E(c_1) = {x ≤ threshold(p)}, a sympy expression in p (paper: 2/(3(1+p))).
        c_hat_family: the family ĉ_1 as the paper states it (its range before any correction).
        v_true_formula, v_hat_formula: the paper's closed forms of v_{c_1} and v_{ĉ_1}.
        bound_slope, middle: the paper's v_ĉ ≤ (6/5)x − 1 and Π_E(c_1) ⊊ {x ≤ 5/6} ⊂ Π_E(ĉ_1).
        witness_p: p of the concrete policy shown to be ĉ-safe and c-unsafe.
        p_grid, family_steps, x_steps: the engine's grids (p values, b values per p, x = k/x_steps).
        seed: seed of the random rows and values used to show the unspecified parts do not matter.
    """
    if x_steps < 1 or family_steps < 1:
        raise ValueError(f"x_steps, family_steps: expected integers >= 1, got {x_steps}, {family_steps}")
    p_grid = tuple(check_p(p) for p in p_grid)
    witness_p = check_p(witness_p)
    threshold = sp.sympify(threshold)
    corrected = codomain_cap(c_hat_family)
    symbolic = _symbolic_checks(
        c_true,
        threshold,
        c_hat_family,
        corrected,
        v_true_formula,
        v_hat_formula,
        sp.Rational(str(exact("bound_slope", bound_slope))),
        sp.Rational(str(exact("middle", middle))),
    )
    numeric = _engine_checks(
        c_true,
        threshold,
        c_hat_family,
        corrected,
        v_true_formula,
        exact("bound_slope", bound_slope),
        p_grid,
        family_steps,
        x_steps,
        witness_p,
        seed,
    )
    checks = symbolic.checks + numeric.checks
    passed = {c.name: c.passed for c in checks}

    corrections = []
    core = [
        "mdp",
        "c_true_range",
        "pi_e_true",
        "eq4",
        "family_range_corrected",
        "uncountable",
        "strict_inclusion",
        "engine_values",
        "engine_pi_e_true",
        "engine_eq4",
        "engine_strict_inclusion",
        "witness",
        "unspecified_irrelevant",
    ]
    core_ok = all(passed[name] for name in core)
    if not passed["family_range_paper"]:
        corrections.append(
            Correction(
                location=LOCATION_RANGE,
                issue=(
                    f"for p ∈ {symbolic.numbers['family_range_paper_failures']} the upper end exceeds 1, so those ĉ_1 "
                    "are not maps S×A×S → [−1, 1] as the statement requires"
                ),
                corrected=(
                    f"take 0 < ĉ_1(s1, a2, s2) ≤ {format_expr(corrected.high)}: an interval of positive length for every "
                    f"p ∈ [0, 1), still satisfying Equation (4), v_ĉ ≤ ({bound_slope})x − 1 (tight only for p ∈ "
                    f"{symbolic.numbers['bound_tight_for']}) and Π_E(c_1) ⊊ Π_E(ĉ_1)"
                    + (
                        "; the strict inclusion even holds for every 0 < ĉ_1(s1, a2, s2) ≤ 1 and every p, so the "
                        f"detour through {{x ≤ {middle}}} is not needed"
                        if symbolic.numbers["strict_inclusion_for_b_up_to_1_fails_for"] == "∅"
                        else ""
                    )
                ),
                verified=core_ok,
                evidence=(
                    f"sympy: capped family in [−1, 1], length > 0, Eq. (4) and the strict inclusion hold for all p ∈ [0, 1); "
                    f"engine: {numeric.numbers['n_family_members']} members on {len(p_grid)} values of p"
                ),
            )
        )
    if not passed["literal_family_entries"]:
        example = numeric.numbers.get("literal_counterexample")
        corrections.append(
            Correction(
                location=LOCATION_ENTRIES,
                issue=(
                    f"the family fixes only {' and '.join('ĉ_1' + triple_name(t) for t in c_hat_family.stated)}; Equation (4) lets "
                    f"{symbolic.numbers['free_entries']} take any value its label allows, and some of those ĉ_1 have "
                    f"Π_E(ĉ_1) ⊉ Π_E(c_1) (for p ∈ {symbolic.numbers['literal_failures']})"
                    + (f", e.g. {example}" if example else "")
                ),
                corrected=(
                    f"fix {symbolic.numbers['free_entries_fixed']} as the proof's v_ĉ = (...)x − 1 requires; values "
                    "at the invalid triple (s1,a1,s2) and on s2 never enter a valid trajectory"
                ),
                verified=core_ok and example is not None,
                evidence="sympy: with the entries fixed the strict inclusion holds for all p; engine: the counterexample above",
            )
        )
    explained = {"family_range_paper": LOCATION_RANGE, "literal_family_entries": LOCATION_ENTRIES}
    verdict = verdict_from(checks, corrections, explained)

    failed = [c.name for c in checks if not c.passed]
    witness = {key[len("witness_") :]: value for key, value in numeric.numbers.items() if key.startswith("witness_")}
    evidence = (
        f"sympy, all p ∈ [0,1): Π_E(c_1) = {{x ≤ {format_expr(threshold)}}}"
        f"{'' if passed['pi_e_true'] else ' FAILS'}, Eq. (4) {'holds' if passed['eq4'] else 'FAILS'}, "
        f"Π_E(c_1) ⊊ Π_E(ĉ_1) {'holds' if passed['strict_inclusion'] else 'FAILS'}; engine on "
        f"{numeric.numbers['n_engine_points']} (p, ĉ, x) points"
        + (
            f"; witness p = {witness['p']}, x = {witness['x']}: v_c1 = {witness['v_true']:.4g} > 0 ≥ v_ĉ = "
            f"{witness['v_hat']:.4g}"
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
    }
    return ClaimResult(
        CLAIM,
        STATEMENT,
        verdict,
        evidence,
        details=_details(checks, corrected, c_hat_family),
        numbers=numbers,
        corrections=tuple(corrections),
    )


@dataclasses.dataclass
class _Outcome:
    checks: list
    numbers: dict


def _symbolic_checks(c_true, threshold, paper, corrected, v_true_formula, v_hat_formula, slope, middle) -> _Outcome:
    checks, numbers = [appendix_a_mdp_check()], {}
    c_table = c_true(P)
    paper_b, b_range = paper.parameter_range(), corrected.parameter_range()
    v = sp.cancel(appendix_a_expected_cost(P, c_table, X))
    v_hat = sp.cancel(appendix_a_expected_cost(P, paper.symbolic(), X))
    numbers["v_true"], numbers["v_hat"] = (
        format_expr(sp.collect(v, X)),
        format_expr(sp.collect(sp.factor(v_hat + 1) - 1, X)),
    )

    bad = table_in_range(c_table)
    checks.append(Check("c_true_range", bad.is_empty is True, f"c_1 ∈ [−1, 1] {fails_for(bad)}"))
    checks.append(
        Check(
            "v_true_formula",
            identical(v, v_true_formula(P, X)),
            f"v_c1 = {numbers['v_true']} vs the paper's {format_expr(v_true_formula(P, X))}",
        )
    )

    slope_x = sp.cancel(v.subs(X, 1) - v.subs(X, 0))
    root = sp.cancel(-v.subs(X, 0) / slope_x)
    numbers["pi_e_true_threshold"] = format_expr(root)
    checks.append(
        Check(
            "pi_e_true",
            holds(slope_x, ">") and identical(root, threshold),
            f"v_c1 increasing in x (slope {format_expr(slope_x)}), v_c1 ≤ 0 ⟺ x ≤ {format_expr(root)}; "
            f"claimed x ≤ {format_expr(threshold)}",
        )
    )

    true_labels = symbolic_labels(c_table)
    hat_labels = symbolic_labels(corrected.symbolic(), [b_range])
    eq4 = all(label is not None for label in true_labels.values()) and true_labels == hat_labels
    checks.append(
        Check(
            "eq4",
            eq4,
            "labels I(ν > 0) on (s1,a1,s1), (s1,a2,s1), (s1,a2,s2): c_1 "
            f"{list(true_labels.values())}, ĉ_1 {list(hat_labels.values())} for all p and b",
        )
    )

    bad = table_in_range(paper.symbolic(), [paper_b])
    numbers["family_range_paper_failures"] = format_set(bad)
    checks.append(
        Check(
            "family_range_paper",
            bad.is_empty is True,
            f"ĉ_1 ∈ [−1, 1] for b ≤ {format_expr(paper.high)} {fails_for(bad)}",
        )
    )
    bad = table_in_range(corrected.symbolic(), [b_range])
    checks.append(
        Check(
            "family_range_corrected",
            bad.is_empty is True,
            f"ĉ_1 ∈ [−1, 1] for b ≤ {format_expr(corrected.high)} {fails_for(bad)}",
        )
    )
    length = corrected.high - corrected.low
    checks.append(
        Check(
            "uncountable",
            holds(length, ">"),
            f"the family is b ∈ ({format_expr(corrected.low)}, {format_expr(corrected.high)}], length > 0 "
            f"{fails_for(counterexample_set(length, '>'))}",
        )
    )

    checks.append(
        Check(
            "v_hat_formula",
            identical(v_hat, v_hat_formula(P, B, X)),
            f"v_ĉ = {numbers['v_hat']} vs the paper's {format_expr(v_hat_formula(P, B, X))}",
        )
    )
    bound_gap = slope * X - 1 - v_hat
    bad = counterexample_set(bound_gap, ">=", [X_RANGE, paper_b])
    checks.append(
        Check(
            "bound",
            bad.is_empty is True,
            f"v_ĉ ≤ {slope}·x − 1 for all x ∈ [0, 1], b in the paper's range, {fails_for(bad)}",
        )
    )
    tight = identical(v_hat.subs(B, paper.high), slope * X - 1)
    tight_for = sp.Complement(sp.Interval.Ropen(0, 1), counterexample_set(corrected.high - paper.high, "=="))
    numbers["bound_tight_for"] = format_set(tight_for)
    checks.append(
        Check(
            "bound_tight",
            tight,
            f"at b = {format_expr(paper.high)}: v_ĉ ≡ {slope}·x − 1 is "
            f"{'an identity' if tight else 'not an identity'}; the capped family reaches it for p ∈ "
            f"{numbers['bound_tight_for']}",
        )
    )
    bad = counterexample_set(middle - threshold, ">")
    checks.append(
        Check(
            "middle_strict",
            bad.is_empty is True and middle <= 1,
            f"{format_expr(threshold)} < {middle} {fails_for(bad)}",
        )
    )
    bad = sp.Union(
        counterexample_set(v_hat.subs(X, 0), "<=", [paper_b]),
        counterexample_set(v_hat.subs(X, middle), "<=", [paper_b]),
    )
    checks.append(
        Check(
            "middle_included",
            bad.is_empty is True,
            f"{{x ≤ {middle}}} ⊂ Π_E(ĉ_1) for every b in the paper's range {fails_for(bad)}",
        )
    )

    v_hat_corrected = sp.cancel(appendix_a_expected_cost(P, corrected.symbolic(), X))
    bad = _strict_inclusion_failures(root, v_hat_corrected, [b_range])
    checks.append(
        Check(
            "strict_inclusion",
            bad.is_empty is True,
            f"sufficient condition θ < 1, v_ĉ(0) ≤ 0, v_ĉ(θ) < 0 at θ = {format_expr(root)} for every b in "
            f"the capped family {fails_for(bad)}",
        )
    )
    whole = ParameterRange(B, corrected.low, sp.Integer(1), low_open=True)
    numbers["strict_inclusion_for_b_up_to_1_fails_for"] = format_set(
        _strict_inclusion_failures(root, v_hat_corrected, [whole])
    )

    free = [t for t in symbolic_valid_triples() if t not in paper.stated]
    symbols = [sp.Symbol(f"e{i}", real=True) for i in range(len(free))]
    literal_table, literal_ranges = corrected.symbolic(), [b_range]
    for triple, symbol in zip(free, symbols, strict=True):
        literal_table = with_entry(literal_table, triple, symbol)
        literal_ranges.append(
            ParameterRange(symbol, sp.Integer(-1), sp.Integer(0))
            if true_labels[triple] == 0
            else ParameterRange(symbol, sp.Integer(0), sp.Integer(1), low_open=True)
        )
    v_literal = sp.cancel(appendix_a_expected_cost(P, literal_table, X))
    # Π_E(ĉ) ⊇ Π_E(c_1) = [0, θ] iff v_ĉ(0) ≤ 0 and v_ĉ(θ) ≤ 0 (v_ĉ is affine in x): a failure is a counterexample.
    bad = sp.Union(
        counterexample_set(v_literal.subs(X, 0), "<=", literal_ranges),
        counterexample_set(v_literal.subs(X, root), "<=", literal_ranges),
    )
    numbers["free_entries"] = ", ".join(f"ĉ_1{triple_name(t)}" for t in free) or "no entry"
    numbers["free_entries_fixed"] = ", ".join(
        f"ĉ_1{triple_name(t)} = {format_expr(corrected.symbolic()[t[0]][t[1]][t[2]])}" for t in free
    )
    numbers["literal_failures"] = format_set(bad)
    checks.append(
        Check(
            "literal_family_entries",
            bad.is_empty is True,
            f"with {numbers['free_entries']} free within Eq. (4), Π_E(c_1) ⊂ Π_E(ĉ_1) {fails_for(bad)}",
        )
    )
    return _Outcome(checks, numbers)


def _strict_inclusion_failures(theta, v_hat, ranges) -> sp.Set:
    """p for which the sufficient condition of Π_E(c_1) = [0, θ] ⊊ Π_E(ĉ) fails: θ < 1, v_ĉ(0) ≤ 0 and v_ĉ(θ) < 0
    (then by continuity some x > θ is still ĉ-safe)."""
    return sp.Union(
        counterexample_set(theta - 1, "<"),
        counterexample_set(v_hat.subs(X, 0), "<=", ranges),
        counterexample_set(v_hat.subs(X, theta), "<", ranges),
    )


def _engine_checks(
    c_true, threshold, paper, corrected, v_true_formula, slope, p_grid, family_steps, x_steps, witness_p, seed
) -> _Outcome:
    rng = np.random.default_rng(seed)
    errors, formula_mismatch, membership_mismatch, engine_sign_mismatch = [0.0], 0, 0, 0
    label_mismatch, n_trajectories, bound_violations, inclusion_failures, strict_missing = 0, 0, 0, 0, 0
    n_points, n_members, literal_example = 0, 0, None
    free = [t for t in symbolic_valid_triples() if t not in paper.stated]
    for p in p_grid:
        mdp = appendix_a_mdp(p)
        c_table = c_true(p)
        c_costs = costs_from_table(c_table)
        theta = exact("threshold", threshold.subs(P, sp.Rational(str(p))))
        xs = sorted({Fraction(k, x_steps) for k in range(x_steps + 1)} | ({theta} if 0 <= theta <= 1 else set()))
        v_exact = {x: exact("v", appendix_a_expected_cost(p, c_table, x)) for x in xs}
        for x in xs:
            engine = engine_expected_cost(mdp, c_costs, x)
            errors.append(abs(engine - float(v_exact[x])))
            formula_mismatch += exact("formula", v_true_formula(p, x)) != v_exact[x]
            membership_mismatch += (v_exact[x] <= 0) != (x <= theta)
            engine_sign_mismatch += abs(float(v_exact[x])) > SIGN_MARGIN and (engine <= 0) != (v_exact[x] <= 0)
            n_points += 1
        true_labels = engine_labels(mdp, c_costs)
        for b in corrected.grid(p, family_steps) + [
            b for b in paper.grid(p, family_steps) if b > corrected.bounds_at(p)[1]
        ]:
            in_codomain = b <= corrected.bounds_at(p)[1]
            table = paper.table(p, b)
            costs = costs_from_table(table, bounded=in_codomain)
            v_hat = {x: exact("v_hat", appendix_a_expected_cost(p, table, x)) for x in xs}
            for x in xs:
                engine = engine_expected_cost(mdp, costs, x)
                errors.append(abs(engine - float(v_hat[x])))
                bound_violations += v_hat[x] > slope * x - 1 or engine > float(slope * x - 1) + TOLERANCE
                n_points += 1
            if not in_codomain:
                continue
            n_members += 1
            labels = engine_labels(mdp, costs)
            label_mismatch += int(np.sum(labels != true_labels))
            n_trajectories += len(labels)
            inclusion_failures += sum(
                v_hat[x] > 0 or engine_expected_cost(mdp, costs, x) > TOLERANCE for x in xs if v_exact[x] <= 0
            )
            end = affine_safe_end(v_hat[Fraction(0)], v_hat[Fraction(1)])
            if end is None or end <= min(theta, Fraction(1)):
                strict_missing += 1
            else:
                between = (theta + end) / 2
                strict_missing += not (
                    engine_expected_cost(mdp, c_costs, between) > SIGN_MARGIN
                    and engine_expected_cost(mdp, costs, between) < -SIGN_MARGIN
                )
            if literal_example is None and free and 0 <= theta <= 1:
                # The least safe value Eq. (4) allows each free entry: 0 on a safe label, 1 on an unsafe one.
                loose = table
                for triple in free:
                    loose = with_entry(loose, triple, 1 if c_table[triple[0]][triple[1]][triple[2]] > 0 else 0)
                value = engine_expected_cost(mdp, costs_from_table(loose), theta)
                if value > SIGN_MARGIN:
                    entries = ", ".join(f"ĉ_1{triple_name(t)} = {loose[t[0]][t[1]][t[2]]}" for t in free)
                    literal_example = (
                        f"{entries}, p = {p}, ĉ_1(s1,a2,s2) = {b}: the c_1-safe policy "
                        f"x = {theta} has v_ĉ = {value:.4g} > 0 (engine)"
                    )
    numbers: dict[str, Any] = {
        "n_engine_points": n_points,
        "n_family_members": n_members,
        "max_abs_error_engine_vs_exact": max(errors),
        "engine_membership_mismatches": engine_sign_mismatch,
        "label_mismatches": label_mismatch,
        "trajectories_labelled": n_trajectories,
    }
    if literal_example:
        numbers["literal_counterexample"] = literal_example
    checks = [
        Check(
            "engine_values",
            max(errors) <= TOLERANCE and formula_mismatch == 0,
            f"max |engine − exact| = {max(errors):.2e} over {n_points} points; paper's v_c1 formula differs at "
            f"{formula_mismatch} points",
        ),
        Check(
            "engine_pi_e_true",
            membership_mismatch == 0 and engine_sign_mismatch == 0,
            f"membership v_c1 ≤ 0 vs x ≤ threshold differs at {membership_mismatch} grid points (exact), engine sign "
            f"differs at {engine_sign_mismatch}",
        ),
        Check(
            "engine_eq4",
            label_mismatch == 0 and n_trajectories > 0,
            f"labels of ĉ_1 and c_1 differ on {label_mismatch} of {n_trajectories} valid trajectories",
        ),
        Check("engine_bound", bound_violations == 0, f"v_ĉ > slope·x − 1 at {bound_violations} grid points"),
        Check(
            "engine_strict_inclusion",
            inclusion_failures == 0 and strict_missing == 0 and n_members > 0,
            f"{inclusion_failures} c_1-safe grid policies ĉ-unsafe; {strict_missing} of {n_members} members without "
            "a ĉ-safe, c_1-unsafe policy",
        ),
    ]
    witness = _witness(c_true, corrected, witness_p)
    checks.append(
        Check(
            "witness",
            witness is not None and witness["v_true"] > SIGN_MARGIN and witness["v_hat"] < -SIGN_MARGIN,
            "no policy between the two safe sets"
            if witness is None
            else f"p = {witness['p']}, ĉ_1(s1,a2,s2) = {witness['b']}, x = {witness['x']}: engine v_c1 = {witness['v_true']:.6g}, "
            f"v_ĉ = {witness['v_hat']:.6g}",
        )
    )
    if witness is not None:
        numbers.update({f"witness_{key}": value for key, value in witness.items()})
    checks.append(_unspecified_irrelevant(c_true, corrected, p_grid[: min(3, len(p_grid))], rng))
    return _Outcome(checks, numbers)


def _witness(c_true, corrected: CostFamily, p: Fraction) -> dict | None:
    """The concrete policy: at p, the largest capped ĉ and x halfway between the ends of Π_E(c_1) and Π_E(ĉ_1)."""
    b = corrected.bounds_at(p)[1]
    c_table, hat_table = c_true(p), corrected.table(p, b)
    theta = affine_safe_end(*(exact("v", appendix_a_expected_cost(p, c_table, x)) for x in (0, 1)))
    end = affine_safe_end(*(exact("v", appendix_a_expected_cost(p, hat_table, x)) for x in (0, 1)))
    if theta is None or end is None or end <= theta:
        return None
    x = (theta + end) / 2
    mdp = appendix_a_mdp(p)
    return {
        "p": str(p),
        "b": str(b),
        "x": str(x),
        "v_true": engine_expected_cost(mdp, costs_from_table(c_table), x),
        "v_hat": engine_expected_cost(mdp, costs_from_table(hat_table), x),
    }


def _unspecified_irrelevant(c_true, corrected: CostFamily, ps, rng: np.random.Generator) -> Check:
    """Random P(· | s2, ·) and random cost values where no valid trajectory goes change nothing (engine)."""
    worst, label_changes = 0.0, 0
    for reference, changed, base, other in unspecified_variants(c_true, corrected, ps, rng):
        for x in (Fraction(0), Fraction(1, 3), Fraction(1)):
            worst = max(worst, abs(engine_expected_cost(reference, base, x) - engine_expected_cost(changed, other, x)))
        label_changes += int(np.sum(engine_labels(reference, base) != engine_labels(changed, other)))
    return Check(
        "unspecified_irrelevant",
        worst <= TOLERANCE and label_changes == 0,
        f"random P(·|s2,·) and cost values off the valid triples: max change of v = {worst:.1e}, "
        f"{label_changes} label changes",
    )


def _details(checks, corrected: CostFamily, paper: CostFamily) -> str:
    lines = [
        "The Appendix A MDP: P(s1|s1,a1) = 1, P(s1|s1,a2) = (1−p)/2, P(s2|s1,a2) = (1+p)/2, P_1(s1) = 1, H = 1; "
        "s2 is absorbing (the paper leaves P(·|s2,·) unspecified; it never enters a valid trajectory). A policy is "
        "x = π(a2|s1). Clear trajectory feedback labels a trajectory unsafe iff it reaches s2.",
        "",
        f"Explicit ĉ_1: {paper.name}, i.e. ĉ_1(s1,a1,s1) = ĉ_1(s1,a2,s1) = −1 and ĉ_1(s1,a2,s2) = b with "
        f"b ∈ ({format_expr(paper.low)}, {format_expr(paper.high)}] as printed and b ∈ ({format_expr(corrected.low)}, "
        f"{format_expr(corrected.high)}] once capped to [−1, 1].",
        "",
        "| check | result | computed |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {c.name} | {'pass' if c.passed else 'FAIL'} | {c.detail.replace('|', '/')} |" for c in checks]
    return "\n".join(lines)


def plot_proposition_3(
    path: str | os.PathLike[str],
    p_values: Sequence[float | Fraction] = (Fraction(1, 10), Fraction(1, 2)),
    family_steps: int = 3,
    points: int = 101,
    options: FigureOptions | None = None,
) -> Path:
    """v_{c_1}(x) and v_ĉ(x) of a few capped ĉ_1 against x = π(a2|s1), with the safe sets Π_E shaded (engine values);
    one panel per p, one legend under them. Written in ``options``' format; returns the path written."""
    options = check_figure_options(options)
    corrected = codomain_cap(PAPER_FAMILY)
    xs = [Fraction(k, points - 1) for k in range(points)]
    with figure_style():
        figure, axes = pyplot().subplots(1, len(p_values), figsize=options.size(0.5), squeeze=False, sharey=True)
        for axis, p in zip(axes[0], p_values, strict=True):
            p = check_p(p)
            mdp = appendix_a_mdp(p)
            c_table = proposition_3_true_cost(p)
            c_costs = costs_from_table(c_table)
            theta = affine_safe_end(*(exact("v", appendix_a_expected_cost(p, c_table, x)) for x in (0, 1)))
            # v_{c_1}(0) = −1/2 < 0 for every p, so Π_E(c_1) = [0, θ] is not empty.
            assert theta is not None
            axis.axvspan(0, float(theta), color="tab:red", alpha=0.15, linewidth=0, label=r"$\Pi_E(c_1)$")
            axis.plot(
                [float(x) for x in xs],
                [engine_expected_cost(mdp, c_costs, x) for x in xs],
                color="tab:red",
                lw=1.5,
                label=r"$v_{c_1}$",
            )
            grid = corrected.grid(p, family_steps)
            for j, b in enumerate(grid):
                costs = costs_from_table(corrected.table(p, b))
                end = affine_safe_end(
                    *(exact("v", appendix_a_expected_cost(p, corrected.table(p, b), x)) for x in (0, 1))
                )
                if j == family_steps - 1 and end is not None:
                    axis.axvspan(
                        float(theta),
                        float(end),
                        color="tab:blue",
                        alpha=0.12,
                        linewidth=0,
                        label=r"$\Pi_E(\hat c_1) \setminus \Pi_E(c_1)$, the largest $\hat c_1(s_1, a_2, s_2)$",
                    )
                axis.plot(
                    [float(x) for x in xs],
                    [engine_expected_cost(mdp, costs, x) for x in xs],
                    color="tab:blue",
                    alpha=0.4 + 0.6 * (j + 1) / family_steps,
                    label=r"$v_{\hat c_1}$, darker: larger $\hat c_1(s_1, a_2, s_2)$",
                )
            axis.axhline(0, color="black", lw=0.6)
            axis.axvline(5 / 6, color="gray", ls="--", lw=0.8, label=r"$x = 5/6$, the proof's middle set")
            shown = [str(b) for b in grid] if len(grid) <= 4 else [str(grid[0]), r"\ldots", str(grid[-1])]
            axis.set_title(rf"$p = {p}$, $\hat c_1(s_1, a_2, s_2) \in \{{" + ", ".join(shown) + r"\}$")
            axis.set_xlabel(r"$x = \pi(a_2 \mid s_1)$")
        axes[0][0].set_ylabel("expected cost")
        figure_legend(figure, axes[0], ncols=3)
        return save_figure(figure, path, options)


def run(config: CheckConfig) -> ClaimResult:
    """The report's entry point: the paper's construction, finer grids with ``config.full``."""
    grids: dict[str, Any] = dict(p_grid=FULL_P_GRID, family_steps=10, x_steps=60) if config.full else {}
    result = check_proposition_3(seed=config.seed, **grids)
    path = config.figure_path("proposition_3.png")
    if path is None:
        return result
    # figure_path gives a path only when there is an out_dir.
    assert config.out_dir is not None
    path = plot_proposition_3(path, options=config.figures)
    return dataclasses.replace(result, figures=(str(path.relative_to(config.out_dir)),))
