"""The cost-augmented product in the PRISM language, so that PRISM or Storm can check this package's numbers.

:func:`to_prism` writes the MDP of Definition 1 together with the integer-scaled cumulative costs of
:mod:`clhf_exact.costs` as one PRISM model, the same product as the cost-augmented layered MDP of
:mod:`clhf_exact.engine.augmented` but built by the model checker itself:

- ``h : [0..H]`` the step (0..H-1 in code, the paper's 1..H; ``h = H`` is after the last action);
- ``s : [0..S]`` the state, where ``s = S`` is a start state from which one step draws S_1 ~ P_1 (PRISM has a
  single initial state); that step does not advance ``h``;
- ``cn : [H·min(0, lo_n)..H·max(0, hi_n)]`` for n = 0..N-1, D·C_{n,h} with D = :attr:`Costs.scale` (lo_n, hi_n
  the extreme integer costs over valid triples), so "C_n > θ_n" is an integer comparison and ties ν = 0 are
  safe exactly as in the engine;
- with ``collapse=True`` (default) a flag ``f : [0..2]``: 0 undecided, 1 safe and 2 violated whatever happens
  next (the rule of :mod:`clhf_exact.engine.augmented`: with r steps left, violated if some C_n + r·lo_n > θ_n, safe
  if every C_n + r·hi_n ≤ θ_n); a decided state forgets C (``cn = 0``). This changes no probability.

Label ``"violated"`` holds at h = H exactly when ν(τ) > 0. Reward structure ``"r"`` pays r̄(s, a) =
E[r(s, a, S')] for the action taken at step h < H, so the total reward ``[C]`` is v_r^π(P_1)
(Definition 2). Without a policy the model is an ``mdp`` whose actions ``a0`` … ``a{A-1}`` are the MDP's; with a
Markov policy π_h(a | s) ``(H, S, A)`` it is the ``dtmc`` of the product under π: formulas ``pi_s_a`` give
π_h(a | s) as a function of h, and the rewards are π-averaged state rewards of the states with h < H.

Numbers are written as rationals p/q whose numerator and denominator stay below :data:`MAX_LITERAL` = 2^62
(Storm parses integer literals as 64-bit integers and refuses longer ones), by this rule:

- a probability row (of P_1, of P(· | s, a), of π_h(· | s)) whose entries are all short rationals (the shortest
  rational whose nearest double is the float has denominator ≤ 10^6, as for costs) is written exactly, the
  difference of its sum to 1 (a float row off by round-off, ≤ 1e-9 by :class:`~clhf_exact.mdp.FiniteMDP`'s check)
  given to its largest entry;
- any other row (probabilities estimated from data, ``rng.dirichlet``) is written on the grid k / 10^15
  (:data:`PROBABILITY_GRID`): each entry rounded to the nearest multiple, a positive entry kept ≥ 10^-15 (the
  support, which the model checkers' graph analyses read, is unchanged), and the difference of the sum to exactly 1
  given to the largest entry; each written entry is within 10^-15 · (row length) + |row sum − 1| of its float;
- an expected reward r̄(s, a) = Σ_s' P(s' | s, a) r(s, a, s') is the exact sum over the written probabilities
  when that is such a short literal, else that sum rounded to the grid k / 10^j with the largest j ≤ 15 that keeps
  k < 2^62 (an absolute error ≤ 10^-j / 2 per step); a reward with |r̄| ≥ 2^62 is refused before anything is
  written (scale the rewards).

Each row sums to exactly 1 (Storm's exact mode needs exact row sums; PRISM reads p/q as a double division), and
the exported model's numbers differ from the engine's by at most H times those per-step errors (≤ 1e-12 for
H ≤ 100 and rewards below 1000).

How a PRISM/Storm user checks this package's numbers (``stormpy`` 2.0, exact arithmetic)::

    import stormpy
    from clhf_exact.io.export import write_prism

    program = stormpy.parse_prism_program(str(write_prism("model.prism", mdp, costs, policy)))
    properties = stormpy.parse_properties('P=? [F "violated"]', program)
    model = stormpy.build_model[stormpy.Rational](program, properties)      # exact rationals
    result = stormpy.model_checking(model, properties[0], only_initial_states=True)   # exact environment
    result.get_value(model.initial_states[0])   # == clhf_exact.violation_probability(mdp, policy, costs)

and, on the model written without a policy, ``Pmin=? [F "violated"]``
(:func:`clhf_exact.solvers.optimal.min_violation_probability`), ``R{"r"}max=? [C]`` (:func:`clhf_exact.solvers.optimal.optimal_value`)
and the C-CMDP optimum (Definition 3) over all history-dependent policies,
``multi(R{"r"}max=? [C], P<=δ [F "violated"])`` (:func:`clhf_exact.solvers.optimal.solve_chance_constrained`; δ as p/q).
Storm's multi-objective method stops at an absolute precision of 1e-4 unless told otherwise:
``env = stormpy.environments.exact(); env.modelchecker().multi().precision = stormpy.Rational(0)`` and
``model_checking(..., environment=env)``. From the command line:
``storm --prism model.prism --prop 'Pmin=? [F "violated"]' --exact``.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from clhf_exact._files import atomic_write_text
from clhf_exact._validation import check_mdp
from clhf_exact.costs import CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.rationals import (
    rational_distribution,
    rational_expected_reward,
)
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy

#: Values of the flag ``f`` (see the module docstring).
OPEN, SAFE, VIOLATED = 0, 1, 2


def _text(value: Fraction) -> str:
    return str(value.numerator) if value.denominator == 1 else f"{value.numerator}/{value.denominator}"


def _as_markov(policy, mdp: FiniteMDP) -> MarkovPolicy:
    if isinstance(policy, AugmentedPolicy):
        raise TypeError(
            "policy: expected a MarkovPolicy or an (H, S, A) array of probabilities, got an AugmentedPolicy "
            "(export its MDP without a policy and let the model checker optimise instead)"
        )
    if not isinstance(policy, MarkovPolicy):
        policy = MarkovPolicy(policy)
    policy.check_compatible(mdp)
    return policy


class _Writer:
    """The pieces of the PRISM text shared by the MDP and the DTMC."""

    def __init__(self, mdp: FiniteMDP, costs, collapse: bool):
        self.mdp, self.costs, self.collapse = mdp, costs, collapse
        self.n = costs.n_constraints
        integer = costs.integer_values[:, mdp.valid]
        self.low, self.high = integer.min(axis=1), integer.max(axis=1)
        self.thresholds = costs.integer_thresholds
        self.distinct: dict[tuple[int, ...], int] = {}
        self.policy_lines: list[str] = []

    def declarations(self) -> list[str]:
        horizon, n_states = self.mdp.horizon, self.mdp.n_states
        lines = [
            f"const int H = {horizon};",
            "",
            "module product",
            "  h : [0..H] init 0;",
            f"  s : [0..{n_states}] init {n_states};  // {n_states} = before S_1 is drawn",
        ]
        if self.collapse:
            lines.append("  f : [0..2] init 0;  // 0 undecided, 1 safe, 2 violated whatever happens next")
        for n in range(self.n):
            low, high = horizon * min(0, int(self.low[n])), horizon * max(0, int(self.high[n]))
            lines.append(f"  c{n} : [{low}..{high}] init 0;  // {self.costs.scale}·C_{n},h")
        return lines

    def _step(self, cost: tuple[int, ...]) -> int:
        """Index of the formulas ``viol_k``/``safe_k`` for a step of integer cost vector ``cost`` ``(N,)``."""
        return self.distinct.setdefault(cost, len(self.distinct))

    def formulas(self) -> list[str]:
        """``viol_k``/``safe_k``: the state reached by a step of cost k is decided violated / safe (at h + 1)."""
        lines = []
        for cost, k in self.distinct.items():
            after = [f"(c{n}+({cost[n]}))" for n in range(self.n)]
            violated = " | ".join(f"{after[n]}+(H-h-1)*({self.low[n]})>{self.thresholds[n]}" for n in range(self.n))
            safe = " & ".join(f"{after[n]}+(H-h-1)*({self.high[n]})<={self.thresholds[n]}" for n in range(self.n))
            lines += [f"formula viol_{k} = {violated};", f"formula safe_{k} = {safe};"]
        return lines + self.policy_lines

    def policy_formula(self, state: int, action: int, column: list[Fraction]) -> None:
        """``pi_s_a`` = π_h(a | s) as a function of h, ``column`` ``(H,)``: a balanced if-then-else over the runs
        of equal values (depth log₂ of their number), so the model checker evaluates few comparisons per state."""
        starts = [h for h in range(len(column)) if h == 0 or column[h] != column[h - 1]]

        def tree(first: int, last: int) -> str:
            if first == last:
                return _text(column[starts[first]])
            middle = (first + last + 1) // 2
            return f"(h<{starts[middle]} ? {tree(first, middle - 1)} : {tree(middle, last)})"

        self.policy_lines.append(f"formula pi_{state}_{action} = {tree(0, len(starts) - 1)};")

    def update(self, target: int | np.integer, cost: tuple[int, ...], open_node: bool) -> str:
        """The assignment of a step from the current state to ``target`` with integer costs ``cost``."""
        parts = [f"(s'={target})", "(h'=h+1)"]
        if not self.collapse:
            parts += [f"(c{n}'=c{n}+({cost[n]}))" for n in range(self.n)]
        elif open_node:
            k = self._step(cost)
            parts.append(f"(f'=viol_{k} ? {VIOLATED} : (safe_{k} ? {SAFE} : {OPEN}))")
            parts += [f"(c{n}'=(viol_{k} | safe_{k}) ? 0 : c{n}+({cost[n]}))" for n in range(self.n)]
        return "&".join(parts)

    def start(self) -> str:
        """The step from the start state that draws S_1 ~ P_1 (C_1 = 0, status decided as for h = 0)."""
        mdp = self.mdp
        states = np.flatnonzero(mdp.initial > 0)
        probabilities = rational_distribution(mdp.initial[states])
        flag = ""
        if self.collapse:
            zero = np.zeros(self.n, dtype=np.int64)
            violated = bool(np.any(zero + mdp.horizon * self.low > self.thresholds))
            safe = bool(np.all(zero + mdp.horizon * self.high <= self.thresholds))
            flag = f"&(f'={VIOLATED if violated else SAFE if safe else OPEN})"
        choices = " + ".join(f"{_text(p)}:(s'={t}){flag}" for p, t in zip(probabilities, states))
        return f"  [] s={mdp.n_states} -> {choices};"

    def label(self) -> str:
        if self.collapse:
            return f'label "violated" = h=H & f={VIOLATED};'
        return 'label "violated" = h=H & (' + " | ".join(f"c{n}>{self.thresholds[n]}" for n in range(self.n)) + ");"

    def guards(self, base: str) -> list[tuple[str, bool]]:
        """The guard variants of a command: one per flag case (open, decided), or ``base`` alone uncollapsed."""
        if not self.collapse:
            return [(base, True)]
        return [(f"{base} & f={OPEN}", True), (f"{base} & f>{OPEN}", False)]

    def step_costs(self, state: int, action: int, targets: np.ndarray) -> list[tuple[int, ...]]:
        return [tuple(int(v) for v in self.costs.integer_values[:, state, action, t]) for t in targets]


def to_prism(
    mdp: FiniteMDP,
    costs: CostsLike,
    policy: MarkovPolicy | npt.ArrayLike | None = None,
    *,
    thresholds: ThresholdsLike | None = None,
    collapse: bool = True,
) -> str:
    """The cost-augmented product of ``mdp`` and ``costs`` (and ``policy``) as a PRISM model (see the module docstring).

    Args:
        mdp: the MDP.
        costs: :class:`~clhf_exact.costs.Costs` or an ``(N, S, A, S)`` array (its exact integer scaling is used).
        policy: None for an ``mdp`` model (the model checker optimises over all policies), or a Markov policy
            π_h(a | s) (:class:`~clhf_exact.policy.MarkovPolicy` or an ``(H, S, A)`` array) for a ``dtmc``.
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        collapse: track the decided flag ``f`` and forget C once the outcome is decided (fewer states, same
            probabilities); ``False`` keeps every C_h.

    Returns:
        The PRISM program text, with label ``"violated"`` and reward structure ``"r"``.
    """
    check_mdp(mdp)
    costs = as_costs(costs, thresholds, mdp)
    if not isinstance(collapse, (bool, np.bool_)):
        raise ValueError(f"collapse: expected True or False, got {collapse!r}")
    writer = _Writer(mdp, costs, bool(collapse))
    body, rewards = [], []
    if policy is None:
        for state in range(mdp.n_states):
            for action in range(mdp.n_actions):
                targets = np.flatnonzero(mdp.transition[state, action] > 0)
                probabilities = rational_distribution(mdp.transition[state, action, targets])
                step_costs = writer.step_costs(state, action, targets)
                for guard, open_node in writer.guards(f"h<H & s={state}"):
                    updates = " + ".join(
                        f"{_text(p)}:{writer.update(t, c, open_node)}"
                        for p, t, c in zip(probabilities, targets, step_costs)
                    )
                    body.append(f"  [a{action}] {guard} -> {updates};")
                reward = rational_expected_reward(
                    probabilities, mdp.reward[state, action, targets], f"(s, a) = ({state}, {action})"
                )
                if reward:
                    rewards.append(f"  [a{action}] h<H & s={state} : {_text(reward)};")
        body.append("  [done] h=H -> true;")
        kind = "mdp"
    else:
        probs = _as_markov(policy, mdp).probs
        for state in range(mdp.n_states):
            steps, reward_terms = [], []
            table = [rational_distribution(row) for row in probs[:, state]]
            for action in range(mdp.n_actions):
                if not any(row[action] for row in table):
                    continue
                writer.policy_formula(state, action, [row[action] for row in table])
                targets = np.flatnonzero(mdp.transition[state, action] > 0)
                probabilities = rational_distribution(mdp.transition[state, action, targets])
                steps += [
                    (f"pi_{state}_{action}*{_text(p)}", t, c)
                    for p, t, c in zip(probabilities, targets, writer.step_costs(state, action, targets))
                ]
                expected = rational_expected_reward(
                    probabilities, mdp.reward[state, action, targets], f"(s, a) = ({state}, {action})"
                )
                if expected:
                    reward_terms.append(f"pi_{state}_{action}*{_text(expected)}")
            for guard, open_node in writer.guards(f"h<H & s={state}"):
                updates = " + ".join(f"{p}:{writer.update(t, c, open_node)}" for p, t, c in steps)
                body.append(f"  [] {guard} -> {updates};")
            if reward_terms:
                rewards.append(f"  h<H & s={state} : {' + '.join(reward_terms)};")
        body.append("  [] h=H -> true;")
        kind = "dtmc"
    header = [
        f"// clhf_exact: cost-augmented product, S = {mdp.n_states}, A = {mdp.n_actions}, H = {mdp.horizon}, "
        f"N = {costs.n_constraints}, costs scaled by D = {costs.scale}, integer thresholds "
        f"{[int(t) for t in costs.integer_thresholds]}; ties nu = 0 are safe",
        kind,
        "",
    ]
    lines = header + writer.declarations() + ["", writer.start()] + body + ["endmodule", ""]
    # PRISM rejects an empty reward structure; an all-zero reward is written as one zero item.
    lines += writer.formulas() + ["", writer.label(), "", 'rewards "r"'] + (rewards or ["  true : 0;"])
    lines += ["endrewards", ""]
    return "\n".join(lines)


def write_prism(
    path: str | os.PathLike[str],
    mdp: FiniteMDP,
    costs: CostsLike,
    policy: MarkovPolicy | npt.ArrayLike | None = None,
    **options: Any,
) -> Path:
    """Write :func:`to_prism` ``(mdp, costs, policy, **options)`` to ``path`` (a ``.prism`` file), atomically
    (:mod:`clhf_exact._files`: a reader never sees half a model); returns the path."""
    text = to_prism(mdp, costs, policy, **options)
    return atomic_write_text(path, text)
