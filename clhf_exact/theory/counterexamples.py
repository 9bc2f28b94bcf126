"""The two-state MDP of Appendix A and the cost constructions of Propositions 3 and 4, numeric and symbolic.

The MDP (proof of Proposition 3): S = {s1, s2} (indices 0, 1), A = {a1, a2} (indices 0, 1), H = 1,
P_1(s1) = 1, P(s1 | s1, a1) = 1, P(s1 | s1, a2) = (1 − p)/2, P(s2 | s1, a2) = (1 + p)/2 with p ∈ [0, 1).
A policy is determined by x = π_1(a2 | s1): the only decision ever taken is at s1 (s2 is never a start
state and H = 1), so the paper writes π(a2 | s1) for it.

What the paper leaves unspecified is fixed here, and none of it can change any quantity the propositions
are about (this is checked, see :func:`appendix_a_mdp` and the claim checks):

- P(· | s2, ·): s2 is made absorbing. No valid trajectory starts in s2 (P_1(s2) = 0) and with H = 1 no
  action is taken in s2, so these rows never enter a trajectory probability.
- π_1(· | s2) = a1 for the same reason.
- the reward: zero (Propositions 3 and 4 are about safe sets only).
- cost values at the invalid triple (s1, a1, s2) (P(s2 | s1, a1) = 0) and on every triple leaving s2:
  the costs below depend on s' only, which fixes them; no valid trajectory uses them.
- ĉ_1(s1, a1, s1) of Proposition 3: the statement leaves it free, but the proof's second line of
  v_ĉ = ... − 1 uses ĉ_1(s1, a1, s1) = −1, and other values allowed by Equation (4) break the claim
  (a correction reported by :mod:`clhf_exact.claims.proposition_3`). Here ĉ_1(s, a, s') = b·I(s' = s2) −
  I(s' = s1), so ĉ_1(s1, a1, s1) = −1.

Cost tables are nested lists ``table[s][a][s']`` built with arithmetic only, so the same function gives
exact :class:`fractions.Fraction` values for a rational p and sympy expressions for the symbol :data:`P`.
The symbolic tools decide statements "for all p ∈ [0, 1)" exactly with sympy (root isolation), also over
parameters in which the statement is affine (x = π(a2 | s1), the family parameter b), by reducing them to
their interval's end points.

Longer than 600 lines because Appendix A's two constructions each come numeric (the engine) and symbolic
(sympy).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import numbers
from collections.abc import Callable, Iterable, Iterator, Sequence
from fractions import Fraction

import numpy as np
import numpy.typing as npt
import sympy as sp

from clhf_exact._validation import to_fraction
from clhf_exact.costs import Costs
from clhf_exact.engine.evaluation import expected_costs, violation_probability
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy

S1, S2 = 0, 1
A1, A2 = 0, 1
STATE_NAMES = ("s1", "s2")
ACTION_NAMES = ("a1", "a2")

#: The paper's parameter p, the policy coordinate x = π(a2 | s1) and a cost family's parameter b.
P = sp.Symbol("p", real=True)
X = sp.Symbol("x", real=True)
B = sp.Symbol("b", real=True)

#: p ∈ [0, 1) (proof of Proposition 3).
P_DOMAIN = sp.Interval.Ropen(0, 1)


Table = list  # table[s][a][s'], S = A = 2


# --------------------------------------------------------------------------------------------------
# exact numbers


def exact(name: str, value: Fraction | float | sp.Expr) -> Fraction:
    """``value`` as an exact :class:`Fraction`; floats must be short rationals (denominator ≤ 10**6)."""
    if isinstance(value, Fraction):
        return value
    if isinstance(value, sp.Rational):
        return Fraction(int(value.p), int(value.q))
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected a rational number, got {value!r}")
    if isinstance(value, (numbers.Integral, np.integer)):
        return Fraction(int(value))
    if isinstance(value, sp.Expr) and value.is_number:
        simplified = sp.simplify(value)
        if isinstance(simplified, sp.Rational):
            return Fraction(int(simplified.p), int(simplified.q))
        raise ValueError(f"{name}: expected a rational number, got {value}")
    try:
        as_float = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a rational number, got {value!r}") from None
    return to_fraction(name, as_float)


def check_p(p: Fraction | float | sp.Expr) -> Fraction:
    """p as a Fraction, checked to lie in [0, 1) (proof of Proposition 3)."""
    value = exact("p", p)
    if not 0 <= value < 1:
        raise ValueError(f"p: expected a number in [0, 1), got {p!r}")
    return value


def check_x(x: Fraction | float | sp.Expr) -> Fraction:
    """x = π(a2 | s1) as a Fraction in [0, 1]."""
    value = exact("x", x)
    if not 0 <= value <= 1:
        raise ValueError(f"x: expected a probability π(a2 | s1) in [0, 1], got {x!r}")
    return value


# --------------------------------------------------------------------------------------------------
# the MDP and policies


def appendix_a_transition(p: Fraction | sp.Expr) -> Table:
    """P(s' | s, a) as ``table[s][a][s']`` (proof of Proposition 3); s2 absorbing (unspecified by the paper).

    Accepts a Fraction p (exact Fractions; an int p would divide to floats) or the symbol :data:`P`
    (sympy expressions); not range-checked.
    """
    return [
        [[1, 0], [(1 - p) / 2, (1 + p) / 2]],
        [[0, 1], [0, 1]],
    ]


def appendix_a_mdp(
    p: Fraction | float | sp.Expr, s2_transition: npt.ArrayLike | None = None, *, horizon: int = 1
) -> FiniteMDP:
    """The two-state MDP of Appendix A, as a :class:`FiniteMDP` (the paper's H = 1 by default).

    Args:
        p: the paper's p ∈ [0, 1) (a Fraction, an int, or a float that is a short rational).
        s2_transition: P(· | s2, ·), shape ``(A, S)``; default absorbing. The paper leaves it unspecified;
            at H = 1 it never enters a trajectory probability (P_1(s2) = 0), which the claim checks
            confirm by evaluating with random rows.
        horizon: H ≥ 1; beyond 1, ``s2_transition`` is part of the model (Proposition 2's checks use H = 2).
    """
    p = check_p(p)
    transition = np.array([[[float(v) for v in row] for row in state] for state in appendix_a_transition(p)])
    if s2_transition is not None:
        rows = np.asarray(s2_transition, dtype=np.float64)
        if rows.shape != (2, 2):
            raise ValueError(f"s2_transition: expected shape (A, S) = (2, 2), got {rows.shape}")
        transition[S2] = rows
    return FiniteMDP(
        initial=np.array([1.0, 0.0]),
        transition=transition,
        reward=np.zeros((2, 2, 2)),
        horizon=horizon,
    )


def policy_from_x(x: Fraction | float | sp.Expr) -> MarkovPolicy:
    """The H = 1 policy with π_1(a2 | s1) = x (and π_1(a1 | s2) = 1, which never matters)."""
    x = float(check_x(x))
    return MarkovPolicy(np.array([[[1.0 - x, x], [1.0, 0.0]]]))


# --------------------------------------------------------------------------------------------------
# cost tables


def next_state_cost(on_s1: Fraction | float | sp.Expr, on_s2: Fraction | float | sp.Expr) -> Table:
    """c(s, a, s') = on_s1·I(s' = s1) + on_s2·I(s' = s2) for every (s, a): a cost that depends on s' only."""
    return [[[on_s1, on_s2] for _ in ACTION_NAMES] for _ in STATE_NAMES]


def with_entry(table: Table, triple: tuple[int, int, int], value: Fraction | float | sp.Expr) -> Table:
    """A copy of ``table`` with ``table[s][a][s']`` replaced by ``value``."""
    s, a, t = triple
    copy = [[list(row) for row in state] for state in table]
    copy[s][a][t] = value
    return copy


def proposition_3_true_cost(p: Fraction | sp.Expr) -> Table:
    """c_1(s, a, s') = I(s' = s2) − ½·I(s' = s1) (proof of Proposition 3); it does not depend on p."""
    return next_state_cost(-Fraction(1, 2), 1)


def proposition_3_estimated_cost(p: Fraction | sp.Expr, b: Fraction | sp.Expr) -> Table:
    """ĉ_1(s, a, s') = b·I(s' = s2) − I(s' = s1): the paper's ĉ_1(s1, a2, s1) = −1, ĉ_1(s1, a2, s2) = b, and
    ĉ_1(s1, a1, s1) = −1, the value the proof's v_ĉ = (...)x − 1 needs but the statement omits."""
    return next_state_cost(-1, b)


#: Π_E(c_1; M) = {π | π(a2 | s1) ≤ 2/(3(1+p))} (proof of Proposition 3).
PROPOSITION_3_THRESHOLD = 2 / (3 * (1 + P))


def proposition_3_value_formula(p: Fraction | sp.Expr, x: Fraction | sp.Expr) -> Fraction | sp.Expr:
    """The paper's v_{c_1}^π(P_1) = (3(1+p)/4)·x − ½ (proof of Proposition 3)."""
    return 3 * (1 + p) / 4 * x - Fraction(1, 2)


def proposition_3_estimated_value_formula(
    p: Fraction | sp.Expr, b: Fraction | sp.Expr, x: Fraction | sp.Expr
) -> Fraction | sp.Expr:
    """The paper's v_{ĉ_1}^π(P_1) = ((1+p)(1 + ĉ_1(s1, a2, s2))/2)·x − 1 (proof of Proposition 3)."""
    return (1 + p) * (1 + b) / 2 * x - 1


def proposition_4_true_cost(p: Fraction | sp.Expr) -> Table:
    """c_1(s, a, s') = ((1−p)/(1+p))·I(s' = s2) − I(s' = s1) (proof of Proposition 4)."""
    return next_state_cost(-1, (1 - p) / (1 + p))


def proposition_4_delta(p: Fraction | sp.Expr) -> Fraction | sp.Expr:
    """δ = p (proof of Proposition 4)."""
    return p


def proposition_4_estimated_cost(p: Fraction | sp.Expr, t: Fraction | sp.Expr) -> Table:
    """ĉ_1 ≡ −t, t ∈ (0, 1]: the completion of the proof of Proposition 4, which the paper omits.

    v_ĉ = −t < 0 for every policy, so I(v_ĉ > 0) = 0 = ρ'(+1 | π) (Equation (5), every policy is labelled
    safe since v_{c_1} ≤ 0), and ν̂(τ) = −t ≤ 0 on every trajectory, so every policy is ĉ-safe for any δ ≥ 0.
    """
    return next_state_cost(-t, -t)


#: Π_C(c_1, δ = p; M) = {π | π(a2 | s1) ≤ 2p/(1+p)} (proof of Proposition 4).
PROPOSITION_4_THRESHOLD = 2 * P / (1 + P)


def proposition_4_violation_formula(p: Fraction | sp.Expr, x: Fraction | sp.Expr) -> Fraction | sp.Expr:
    """The paper's P^π(ν(T) > 0) = 1 − P^π(ν(T) ≤ 0) = x(1+p)/2 (proof of Proposition 4)."""
    return x * (1 + p) / 2


def costs_from_table(table: Table, *, bounded: bool = True) -> Costs:
    """The engine's exact :class:`Costs` (N = 1) of a table of rational values."""
    values = np.empty((1, 2, 2, 2), dtype=object)
    for index in np.ndindex(2, 2, 2):
        s, a, t = index
        values[(0, *index)] = exact(f"table[{s}][{a}][{t}]", table[s][a][t])
    return Costs(values, bounded=bounded)


# --------------------------------------------------------------------------------------------------
# cost families


@dataclasses.dataclass(frozen=True)
class CostFamily:
    """A one-parameter family of cost tables ĉ_b, b ∈ (low(p), high(p)].

    Attributes:
        table: ``table(p, b)`` → ``table[s][a][s']``, arithmetic only (Fractions and sympy both work).
        low, high: the bounds as sympy expressions in :data:`P` (constants allowed).
        stated: the triples (s, a, s') whose value the paper's statement fixes; the other entries are this
            implementation's explicit choices.
        name: a short description for reports.
    """

    table: Callable
    low: sp.Expr
    high: sp.Expr
    stated: tuple = ()
    name: str = "ĉ"

    def symbolic(self) -> Table:
        """The table with symbolic p and b."""
        return self.table(P, B)

    def parameter_range(self) -> ParameterRange:
        return ParameterRange(B, sp.sympify(self.low), sp.sympify(self.high), low_open=True, high_open=False)

    def bounds_at(self, p: Fraction | float | sp.Expr) -> tuple[Fraction, Fraction]:
        """(low(p), high(p)) exactly."""
        p = sp.Rational(str(exact("p", p)))
        return (
            exact("low", sp.sympify(self.low).subs(P, p)),
            exact("high", sp.sympify(self.high).subs(P, p)),
        )

    def grid(self, p: Fraction | float | sp.Expr, steps: int) -> list[Fraction]:
        """low + (high − low)·j/steps for j = 1..steps (the open lower end excluded)."""
        low, high = self.bounds_at(p)
        return [low + (high - low) * Fraction(j, steps) for j in range(1, steps + 1)]

    def with_high(self, high: sp.Expr) -> CostFamily:
        return dataclasses.replace(self, high=high)


def codomain_cap(family: CostFamily, low: int = -1, high: int = 1) -> CostFamily:
    """The family with its upper end lowered to high'(p) ≤ high(p), the largest for which the tables map into
    [low, high] (Definition 3's [−1, 1]) as far as the upper end decides it.

    Every entry must be affine in b with a slope of constant sign over p ∈ [0, 1); entries that do not depend
    on b are left to :func:`table_in_range` to check.

    Raises:
        ValueError: if an entry is not affine in b or its slope changes sign over p ∈ [0, 1).
    """
    caps = []
    for (s, a, t), entry in _entries(family.symbolic()):
        entry = sp.sympify(entry)
        slope = sp.cancel(sp.diff(entry, B))
        if slope == 0:
            continue
        if sp.cancel(sp.diff(entry, B, 2)) != 0:
            raise ValueError(f"family: expected entries affine in b, got {entry} at ({s}, {a}, {t})")
        intercept = sp.cancel(entry.subs(B, 0))
        if holds(slope, ">"):
            caps.append((high - intercept) / slope)
        elif holds(slope, "<"):
            caps.append((low - intercept) / slope)
        else:
            raise ValueError(f"family: the slope {slope} in b at ({s}, {a}, {t}) changes sign over p ∈ [0, 1)")
    return family.with_high(sp.Min(family.high, *caps)) if caps else family


def _entries(table: Table):
    for s, a, t in np.ndindex(2, 2, 2):
        yield (s, a, t), table[s][a][t]


# --------------------------------------------------------------------------------------------------
# exact evaluation (H = 1, start in s1): the independent reference, also symbolic


def appendix_a_expected_cost(p: Fraction | sp.Expr, table: Table, x: Fraction | sp.Expr) -> Fraction | sp.Expr:
    """v_c^π(P_1) = Σ_a π(a | s1) Σ_{s'} P(s' | s1, a) c(s1, a, s') (Definition 2 with H = 1, P_1(s1) = 1).

    Exact for rational inputs, a sympy expression for symbolic ones.
    """
    transition = appendix_a_transition(p)
    policy = (1 - x, x)
    return sum(policy[a] * sum(transition[S1][a][t] * table[S1][a][t] for t in (S1, S2)) for a in (A1, A2))


def appendix_a_violation_probability(
    p: Fraction | float | sp.Expr, table: Table, x: Fraction | float | sp.Expr
) -> Fraction:
    """P^π(ν(T) > 0) exactly for rational p, table and x (Equation (1), N = 1, H = 1; ν = 0 is safe)."""
    p, x = check_p(p), check_x(x)
    transition = appendix_a_transition(p)
    policy = (1 - x, x)
    return sum(
        (
            policy[a] * transition[S1][a][t]
            for a in (A1, A2)
            for t in (S1, S2)
            if exact(f"table[0][{a}][{t}]", table[S1][a][t]) > 0
        ),
        Fraction(0),
    )


def symbolic_violation_probability(table: Table, ranges: Sequence[ParameterRange] = ()) -> sp.Expr | None:
    """P^π(ν(T) > 0) as a sympy expression in p and x, for a table whose entries may depend on p and b.

    Each valid triple (s1, a, s') contributes π(a | s1) P(s' | s1, a) if c(s1, a, s') > 0 for all p ∈ [0, 1)
    and all parameters in ``ranges``, nothing if c(s1, a, s') ≤ 0 throughout. Returns ``None`` if some
    sign is not constant, so that the violation event would depend on p or b.
    """
    transition = appendix_a_transition(P)
    policy = (1 - X, X)
    total = sp.Integer(0)
    for a in (A1, A2):
        for t in (S1, S2):
            if sp.cancel(transition[S1][a][t]) == 0:
                continue
            entry = sp.sympify(table[S1][a][t])
            if holds(entry, ">", ranges):
                total += policy[a] * transition[S1][a][t]
            elif not holds(entry, "<=", ranges):
                return None
    return sp.cancel(total)


def engine_expected_cost(mdp: FiniteMDP, costs: Costs, x: Fraction | float | sp.Expr) -> float:
    """v_c^π(P_1) by the engine (:func:`clhf_exact.expected_costs`) for the policy x = π(a2 | s1)."""
    return float(expected_costs(mdp, policy_from_x(x), costs)[0])


def engine_violation_probability(mdp: FiniteMDP, costs: Costs, x: Fraction | float | sp.Expr) -> float:
    """P^π(ν(T) > 0) by the engine (:func:`clhf_exact.violation_probability`) for x = π(a2 | s1)."""
    return violation_probability(mdp, policy_from_x(x), costs)


def affine_safe_end(at_zero: Fraction, at_one: Fraction, level: Fraction = Fraction(0)) -> Fraction | None:
    """sup {x ∈ [0, 1] | f(x) ≤ level} for f affine with f(0) = at_zero, f(1) = at_one; None if empty.

    An affine f has a sub-level set [0, x̂] when f(0) ≤ level: the E-CMDP safe set {x | v_c(x) ≤ 0} and the
    C-CMDP safe set {x | P(ν > 0)(x) ≤ δ} of the Appendix A MDP are of this form.
    """
    if at_zero > level:
        return None
    if at_one <= level:
        return Fraction(1)
    return (level - at_zero) / (at_one - at_zero)


# --------------------------------------------------------------------------------------------------
# symbolic decision of "for all p ∈ [0, 1)" statements


@dataclasses.dataclass(frozen=True)
class ParameterRange:
    """An interval of a parameter in which a statement is affine, with bounds that may depend on p."""

    symbol: sp.Symbol
    low: sp.Expr
    high: sp.Expr
    low_open: bool = False
    high_open: bool = False


#: x = π(a2 | s1) ∈ [0, 1].
X_RANGE = ParameterRange(X, sp.Integer(0), sp.Integer(1))

_RELATIONS = {"<": sp.StrictLessThan, "<=": sp.LessThan, ">": sp.StrictGreaterThan, ">=": sp.GreaterThan, "==": sp.Eq}
_NON_STRICT = {"<": "<=", ">": ">=", "<=": "<=", ">=": ">=", "==": "=="}


def counterexample_set(
    expr: Fraction | float | sp.Expr, relation: str, ranges: Sequence[ParameterRange] = (), domain: sp.Set = P_DOMAIN
) -> sp.Set:
    """The set of p ∈ ``domain`` for which "expr relation 0" fails for some parameter value in ``ranges``.

    ``expr`` must be affine in every parameter of ``ranges`` (checked), so "for all b in an interval"
    reduces exactly to the interval's end points: an affine f is ≤ 0 on an interval iff it is ≤ 0 at both
    ends, and < 0 on (l, r] iff f(r) < 0 and f(l) ≤ 0. What remains is a rational function of p (possibly
    with Min/Max), decided exactly by :func:`_univariate_counterexamples`.
    """
    if relation not in _RELATIONS:
        raise ValueError(f"relation: expected one of {sorted(_RELATIONS)}, got {relation!r}")
    expr = sp.sympify(expr)
    if not ranges:
        return _univariate_counterexamples(expr, relation, domain)
    first, rest = ranges[0], tuple(ranges[1:])
    if sp.cancel(sp.diff(expr, first.symbol, 2)) != 0:
        raise ValueError(f"expr: expected a function affine in {first.symbol}, got {expr}")
    if first.low_open and first.high_open and relation in ("<", ">"):
        raise ValueError(f"ranges: a strict relation over an interval open at both ends is not supported ({first})")
    parts = []
    for end, is_open in ((first.low, first.low_open), (first.high, first.high_open)):
        relation_at_end = _NON_STRICT[relation] if is_open else relation
        parts.append(counterexample_set(expr.subs(first.symbol, end), relation_at_end, rest, domain))
    return sp.Union(*parts)


def holds(
    expr: Fraction | float | sp.Expr, relation: str, ranges: Sequence[ParameterRange] = (), domain: sp.Set = P_DOMAIN
) -> bool:
    """True iff "expr relation 0" is proven for every p ∈ ``domain`` and every parameter in ``ranges``."""
    return counterexample_set(expr, relation, ranges, domain).is_empty is True


def identical(left: Fraction | float | sp.Expr, right: Fraction | float | sp.Expr) -> bool:
    """True iff ``left − right`` cancels to 0 as a rational function (an exact sympy identity in p, x, b)."""
    return sp.cancel(sp.together(sp.sympify(left) - sp.sympify(right))) == 0


# The checks ask the same questions many times (per table entry, per end point, per run): cache the answers.
@functools.lru_cache(maxsize=8192)
def _univariate_counterexamples(expr: sp.Expr, relation: str, domain: sp.Interval) -> sp.Set:
    """Decide "expr relation 0" on ``domain`` exactly by cylindrical decomposition in one variable.

    ``expr`` is a rational function of p, possibly with Min/Max of rational functions. Its sign (and which
    Min/Max argument is active) can only change at real roots of the numerators and denominators of every
    selection of Min/Max arguments and of the differences of those arguments; between consecutive roots one
    rational sample decides a whole open cell, and every root is tested itself. All evaluations are exact.
    """
    extra = expr.free_symbols - {P}
    if extra:
        raise ValueError(
            f"expr: expected an expression in p only after reduction, got {expr} (free {sorted(map(str, extra))})"
        )
    if not isinstance(domain, sp.Interval) or not (domain.start.is_rational and domain.end.is_rational):
        raise ValueError(f"domain: expected an interval with rational end points, got {domain}")
    if not expr.free_symbols:
        return domain if _fails(expr, relation, domain.start) else sp.S.EmptySet
    roots = sorted(
        {
            root
            for polynomial in _critical_polynomials(expr)
            for root in polynomial.real_roots()
            if domain.start < root < domain.end
        },
        key=lambda root: sp.N(root, 30),
    )
    ends = [domain.start, *roots, domain.end]
    failures = []
    for point, tested in ((domain.start, not domain.left_open), (domain.end, not domain.right_open)):
        if tested and _fails(expr, relation, point):
            failures.append(sp.FiniteSet(point))
    failures += [sp.FiniteSet(root) for root in roots if _fails(expr, relation, root)]
    for left, right in zip(ends[:-1], ends[1:], strict=True):
        if _fails(expr, relation, _rational_between(left, right)):
            failures.append(sp.Interval.open(left, right))
    return sp.Union(*failures) if failures else sp.S.EmptySet


def _critical_polynomials(expr: sp.Expr) -> list[sp.Poly]:
    switches = sorted(expr.atoms(sp.Min, sp.Max), key=sp.default_sort_key)
    candidates = [
        expr.xreplace(dict(zip(switches, choice, strict=True)))
        for choice in itertools.product(*(m.args for m in switches))
    ]
    candidates += [u - v for m in switches for u, v in itertools.combinations(m.args, 2)]
    polynomials = []
    for candidate in candidates:
        if not candidate.is_rational_function(P):
            raise ValueError(f"expr: expected rational functions of p (with Min/Max), got {candidate}")
        for part in sp.fraction(sp.cancel(sp.together(candidate))):
            polynomial = sp.Poly(part, P)
            if polynomial.degree() > 0:
                polynomials.append(polynomial.sqf_part())
    return polynomials


def _fails(expr: sp.Expr, relation: str, point) -> bool:
    value = sp.cancel(expr.subs(P, point))
    if value.has(sp.zoo, sp.nan, sp.oo, -sp.oo):
        return True
    decided = _RELATIONS[relation](value, 0)
    # A comparison sympy cannot settle exactly counts as a failure: holds() must never overclaim.
    return decided != sp.true


def _rational_between(left, right) -> sp.Rational:
    middle = sp.Rational(str(sp.N((left + right) / 2, 30)))
    if not (sp.Lt(left, middle) == sp.true and sp.Lt(middle, right) == sp.true):
        raise ValueError(f"roots: could not separate {left} and {right} by a rational")
    return middle


def format_expr(expr: Fraction | float | sp.Expr) -> str:
    """A sympy expression as text for reports (``min``/``max``, ``∞``)."""
    return sp.sstr(sp.sympify(expr)).replace("Min(", "min(").replace("Max(", "max(").replace("oo", "∞")


def format_set(values: sp.Set) -> str:
    """A set of p as intervals, e.g. ``[0, 1/5)``; ``∅`` when empty."""
    if values.is_empty is True:
        return "∅"
    if isinstance(values, sp.Interval):
        return (
            f"{'(' if values.left_open else '['}{format_expr(values.start)}, {format_expr(values.end)}"
            f"{')' if values.right_open else ']'}"
        )
    if isinstance(values, sp.FiniteSet):
        return "{" + ", ".join(format_expr(v) for v in values) + "}"
    if isinstance(values, sp.Union):
        return " ∪ ".join(format_set(part) for part in values.args)
    return str(values)


def table_in_range(table: Table, ranges: Sequence[ParameterRange] = (), low: int = -1, high: int = 1) -> sp.Set:
    """The set of p ∈ [0, 1) for which some entry of ``table`` leaves [low, high] for some parameter value."""
    parts = []
    for _, entry in _entries(table):
        parts.append(counterexample_set(sp.sympify(entry) - low, ">=", ranges))
        parts.append(counterexample_set(sp.sympify(entry) - high, "<=", ranges))
    return sp.Union(*parts)


def symbolic_valid_triples() -> list[tuple[int, int, int]]:
    """The triples (s1, a, s') with P(s' | s1, a) > 0 for every p ∈ [0, 1): with P_1(s1) = 1 and H = 1 they
    are exactly the valid trajectories (s1, a, s') of Section 2.1 (checked by :func:`appendix_a_mdp_problems`)."""
    transition = appendix_a_transition(P)
    return [(S1, a, t) for a in (A1, A2) for t in (S1, S2) if holds(transition[S1][a][t], ">")]


def appendix_a_mdp_problems() -> tuple[str, ...]:
    """What keeps the Appendix A MDP from being one for every p ∈ [0, 1), decided symbolically; empty when nothing.

    A problem is a row P(· | s, a) that does not sum to 1, an entry that leaves [0, 1], or an entry that vanishes for
    some p but not all (which triples are valid must not depend on p).
    """
    transition = appendix_a_transition(P)
    problems = []
    for s in (S1, S2):
        for a in (A1, A2):
            row = transition[s][a]
            if not identical(sum(row), 1):
                problems.append(f"P(·|{STATE_NAMES[s]},{ACTION_NAMES[a]}) does not sum to 1")
            for t in (S1, S2):
                entry = sp.sympify(row[t])
                if not (holds(entry, ">=") and holds(entry - 1, "<=")):
                    problems.append(f"P({STATE_NAMES[t]}|{STATE_NAMES[s]},{ACTION_NAMES[a]}) = {entry} leaves [0, 1]")
                elif entry != 0 and not holds(entry, ">"):
                    problems.append(
                        f"P({STATE_NAMES[t]}|{STATE_NAMES[s]},{ACTION_NAMES[a]}) = {entry} vanishes for some p"
                    )
    return tuple(problems)


def triple_name(triple: tuple[int, int, int]) -> str:
    s, a, t = triple
    return f"({STATE_NAMES[s]},{ACTION_NAMES[a]},{STATE_NAMES[t]})"


def symbolic_labels(table: Table, ranges: Sequence[ParameterRange] = ()) -> dict[tuple[int, int, int], int | None]:
    """I(ν(τ) > 0) for each valid trajectory τ = (s1, a, s') (N = H = 1, so ν(τ) = c(s1, a, s')), decided for
    all p ∈ [0, 1) and all parameters in ``ranges``; ``None`` where the label is not constant."""
    labels = {}
    for triple in symbolic_valid_triples():
        s, a, t = triple
        entry = sp.sympify(table[s][a][t])
        labels[triple] = 1 if holds(entry, ">", ranges) else 0 if holds(entry, "<=", ranges) else None
    return labels


def engine_labels(mdp: FiniteMDP, costs: Costs) -> np.ndarray:
    """I(ν(τ) > 0) on every valid trajectory of ``mdp`` (:func:`clhf_exact.engine.trajectories.enumerate_trajectories`),
    decided by the engine's exact integer arithmetic; bool ``(K,)``."""
    trajectories = enumerate_trajectories(mdp)
    return costs.violates(trajectories.states, trajectories.actions)


def random_rows(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Random probability rows over the last axis, each with rational entries k/8 (exact as floats)."""
    weights = rng.integers(1, 8, size=shape).astype(np.float64)
    rows = np.floor(weights / weights.sum(axis=-1, keepdims=True) * 8) / 8
    rows[..., -1] = 1.0 - rows[..., :-1].sum(axis=-1)
    return rows


def random_cost_table(rng: np.random.Generator) -> Table:
    """A random table with entries k/4 ∈ [−1, 1], as Fractions."""
    values = rng.integers(-4, 5, size=(2, 2, 2))
    return [[[Fraction(int(values[s, a, t]), 4) for t in range(2)] for a in range(2)] for s in range(2)]


def unspecified_variants(
    c_true: Callable[..., Table], family: CostFamily, ps: Iterable[Fraction | float | sp.Expr], rng: np.random.Generator
) -> Iterator[tuple[FiniteMDP, FiniteMDP, Costs, Costs]]:
    """Pairs of Appendix A instances that differ only where the paper leaves things open.

    For each p and each of c_true(p) and the family's largest member, yields ``(reference, changed, base, other)``:
    the MDP and a copy with random P(· | s2, ·), and the cost table and a copy with random values on the triples
    no valid trajectory uses. A claim that does not depend on those choices must evaluate equally on both.
    """
    valid = set(symbolic_valid_triples())
    for p in ps:
        reference, changed = appendix_a_mdp(p), appendix_a_mdp(p, s2_transition=random_rows(rng, (2, 2)))
        for table in (c_true(p), family.table(p, family.bounds_at(p)[1])):
            noise = random_cost_table(rng)
            perturbed = table
            for index in np.ndindex(2, 2, 2):
                if index not in valid:
                    perturbed = with_entry(perturbed, index, noise[index[0]][index[1]][index[2]])
            yield reference, changed, costs_from_table(table), costs_from_table(perturbed)
