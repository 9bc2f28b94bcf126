"""Exact rationals on request: P^π(ν(T) > 0), v_r^π, v^π_{c_n} and the Theorem 2 gradient as fractions.

The float engine (:mod:`clhf_exact.engine.evaluation`, :mod:`clhf_exact.engine.gradients`) decides the violation event exactly
(integer cumulative costs) but sums probabilities in float64. Here the same forward and backward passes run on the
same structure — the cost-augmented layered MDP of :mod:`clhf_exact.engine.augmented`, whose nodes and transitions are
exact already — in rational arithmetic, with python-flint's ``fmpq`` when it is installed and
:class:`fractions.Fraction` otherwise; results are returned as :class:`fractions.Fraction`.

Reading the floats: every probability row (P_1, P(· | s, a), π_h(· | s) or a cost-augmented policy's row) and every
expected reward r̄(s, a) is read by the rule of :mod:`clhf_exact.io.export` (the PRISM export Storm checks): a row
whose entries are all short rationals (the shortest fraction with denominator ≤ 10⁶ whose nearest double is the
float) is read exactly, the difference of its sum to 1 given to its largest entry; any other row is read on the grid
k/10¹⁵. So the numbers here equal, as rationals, Storm's exact-mode results on the exported model. Costs and
thresholds are the exact integers of :class:`~clhf_exact.costs.Costs`.

The gradient is with respect to the softmax parameters v of π_v = softmax(v) (Theorem 2), at the rational policy
read from π_v's floats; ∂P/∂v[h, s, b] = π_h(b | s) (W_h(s, b) − Σ_a π_h(a | s) W_h(s, a)) with
W_h(s, a) = Σ_C μ_h(s, C) P_h(s, a, C) (Remark 2's baseline cancels exactly in this form).

Rational arithmetic costs ~10⁴× float64, so the problem is refused past :data:`MAX_EXACT_ENTRIES` transition
entries (summed over layers) with a ``ValueError``.
"""

from __future__ import annotations

from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

from clhf_exact.budget import MemoryBudget
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.engine.rationals import rational_distribution, rational_expected_reward
from clhf_exact.mdp import FiniteMDP

if TYPE_CHECKING:
    from clhf_exact.policy import AugmentedPolicy, MarkovPolicy

try:  # python-flint: ~10× faster rationals; optional (pip install python-flint)
    import flint

    _fmpq: type[flint.fmpq] | None = flint.fmpq
except ImportError:  # pragma: no cover - exercised where python-flint is absent
    _fmpq = None

#: Largest Σ_h nnz(transitions[h]) the exact passes accept.
MAX_EXACT_ENTRIES = 2_000_000


def backend() -> str:
    """``"flint"`` (python-flint's ``fmpq``) or ``"fractions"``: the rationals in use."""
    return "flint" if _fmpq is not None else "fractions"


def _rational(value: Fraction):
    return _fmpq(value.numerator, value.denominator) if _fmpq is not None else value


def _to_fraction(value) -> Fraction:
    if isinstance(value, Fraction):
        return value
    if _fmpq is not None and isinstance(value, _fmpq):
        return Fraction(int(value.p), int(value.q))
    return Fraction(value)


def _zeros(shape) -> np.ndarray:
    array = np.empty(shape, dtype=object)
    array.fill(_rational(Fraction(0)))
    return array


def _row(probabilities: np.ndarray) -> list:
    """One probability row read as rationals summing to exactly 1 (the export's rule, module docstring)."""
    return [_rational(value) for value in rational_distribution(np.asarray(probabilities, dtype=np.float64))]


class _ExactMDP:
    """The rationals of an MDP: P_1 ``(S,)``, P ``(S, A, S)``, r̄ ``(S, A)`` and c̄_n ``(N, S, A)`` as object arrays."""

    def __init__(self, mdp: FiniteMDP, costs: Costs):
        n_states, n_actions = mdp.n_states, mdp.n_actions
        self.initial = np.array(_row(mdp.initial), dtype=object)
        self.transition = np.empty((n_states, n_actions, n_states), dtype=object)
        self.reward = np.empty((n_states, n_actions), dtype=object)
        self.costs = _zeros((costs.n_constraints, n_states, n_actions))
        integer = costs.integer_values
        for s in range(n_states):
            for a in range(n_actions):
                row = rational_distribution(mdp.transition[s, a])
                self.transition[s, a] = [_rational(p) for p in row]
                self.reward[s, a] = _rational(rational_expected_reward(row, mdp.reward[s, a], f"(s, a) = ({s}, {a})"))
                for n in range(costs.n_constraints):
                    self.costs[n, s, a] = _rational(
                        sum(
                            (p * Fraction(int(c), costs.scale) for p, c in zip(row, integer[n, s, a]) if p), Fraction(0)
                        )
                    )


def _layered(mdp: FiniteMDP, costs: Costs, memory_budget) -> LayeredMDP:
    layered = layered_mdp(mdp, costs, memory_budget=memory_budget)
    entries = sum(matrix.nnz for matrix in layered.transitions)
    if entries > MAX_EXACT_ENTRIES:
        raise ValueError(
            f"exact: the layered MDP has {entries:,} transition entries, more than the "
            f"{MAX_EXACT_ENTRIES:,} that exact rational arithmetic handles in reasonable time; use "
            "exact=False (float64, rounding bound in the docstring) or a smaller problem"
        )
    return layered


def _policy_rows(layered: LayeredMDP, policy):
    """``rows(h)`` → object ``(n_h, A)``: π_h on the nodes of layer h as rationals (each distinct row read once)."""
    from clhf_exact.policy import AugmentedPolicy

    cache: dict[bytes, list] = {}

    def read(row: np.ndarray) -> list:
        key = row.tobytes()
        if key not in cache:
            cache[key] = _row(row)
        return cache[key]

    def rows(h: int) -> np.ndarray:
        table = policy.probs[h] if isinstance(policy, AugmentedPolicy) else policy.probs[h][layered.layers[h].states]
        out = np.empty(table.shape, dtype=object)
        for i, row in enumerate(table):
            out[i] = read(row)
        return out

    return rows


def _steps(layered: LayeredMDP, exact: _ExactMDP):
    """Per layer: COO rows (node·A + a), columns and the exact P(s' | s, a) of each entry."""
    n_actions = layered.mdp.n_actions
    steps = []
    for h, matrix in enumerate(layered.transitions):
        coo = matrix.tocoo()
        nodes, actions = np.divmod(coo.row, n_actions)
        states, next_states = layered.layers[h].states[nodes], layered.layers[h + 1].states[coo.col]
        steps.append((coo.row, coo.col, exact.transition[states, actions, next_states]))
    return steps


def _forward(layered: LayeredMDP, exact: _ExactMDP, rows, steps):
    """Exact node masses μ_h ``(n_h,)`` for h = 0..H and the occupancy Σ_h,nodes of each (s, a) ``(S, A)``."""
    mdp = layered.mdp
    initial_states = layered.layers[0].states
    mass = exact.initial[initial_states]
    masses = [mass]
    occupancy = _zeros((mdp.n_states, mdp.n_actions))
    for h, (row, column, probability) in enumerate(steps):
        flow = mass[:, None] * rows(h)  # (n_h, A)
        np.add.at(
            occupancy,
            (np.repeat(layered.layers[h].states, mdp.n_actions), np.tile(np.arange(mdp.n_actions), len(mass))),
            flow.ravel(),
        )
        mass = _zeros(layered.layers[h + 1].size)
        np.add.at(mass, column, flow.ravel()[row] * probability)
        masses.append(mass)
    return masses, occupancy


def outcomes(
    mdp: FiniteMDP, policy: MarkovPolicy | AugmentedPolicy, costs: Costs, memory_budget: MemoryBudget = None
) -> tuple[Fraction, Fraction, list[Fraction]]:
    """(v_r^π, P^π(ν(T) > 0), [v^π_{c_n}]) exactly, for a Markov policy or a cost-augmented policy on the cached
    layered MDP of (mdp, costs)."""
    from clhf_exact.policy import AugmentedPolicy

    layered = policy.layered if isinstance(policy, AugmentedPolicy) else _layered(mdp, costs, memory_budget)
    exact = _ExactMDP(mdp, costs)
    masses, occupancy = _forward(layered, exact, _policy_rows(layered, policy), _steps(layered, exact))
    violation = sum(masses[-1][layered.violated], _rational(Fraction(0)))
    value = sum((occupancy * exact.reward).ravel(), _rational(Fraction(0)))
    expected = [sum((occupancy * exact.costs[n]).ravel(), _rational(Fraction(0))) for n in range(costs.n_constraints)]
    return _to_fraction(value), _to_fraction(violation), [_to_fraction(v) for v in expected]


def violation_gradient(
    mdp: FiniteMDP, probs: np.ndarray, costs: Costs, memory_budget: MemoryBudget = None
) -> np.ndarray:
    """Theorem 2 in rationals for the softmax policy with probabilities ``probs`` ``(H, S, A)``: an object array
    ``(H, S, A)`` of :class:`fractions.Fraction`, ∂P/∂v[h, s, b] (module docstring)."""
    from clhf_exact.policy import MarkovPolicy

    layered = _layered(mdp, costs, memory_budget)
    exact = _ExactMDP(mdp, costs)
    rows = _policy_rows(layered, MarkovPolicy(probs))
    steps = _steps(layered, exact)
    masses, _ = _forward(layered, exact, rows, steps)
    n_states, n_actions = mdp.n_states, mdp.n_actions
    one, zero = _rational(Fraction(1)), _rational(Fraction(0))
    values = np.array([one if v else zero for v in layered.violated], dtype=object)
    gradient = np.empty((layered.horizon, n_states, n_actions), dtype=object)
    for h in range(layered.horizon - 1, -1, -1):
        row, column, probability = steps[h]
        to_go = _zeros(layered.layers[h].size * n_actions)
        np.add.at(to_go, row, probability * values[column])
        to_go = to_go.reshape(-1, n_actions)  # P_h(node, a)
        policy = rows(h)
        weights = _zeros((n_states, n_actions))  # W_h(s, a)
        states = layered.layers[h].states
        np.add.at(
            weights,
            (np.repeat(states, n_actions), np.tile(np.arange(n_actions), len(states))),
            (masses[h][:, None] * to_go).ravel(),
        )
        state_policy = np.array([_row(p) for p in probs[h]], dtype=object)  # (S, A)
        baseline = (state_policy * weights).sum(axis=1)
        gradient[h] = state_policy * (weights - baseline[:, None])
        values = (policy * to_go).sum(axis=1)
    out = np.empty(gradient.shape, dtype=object)
    for index, value in np.ndenumerate(gradient):
        out[index] = _to_fraction(value)
    return out
