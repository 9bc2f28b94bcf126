"""The paper's FrozenLake layout (Section 6.1) generalised to L×L, with N = 1 or 2 constraints, to grow the problem.

Cell (row, col) is state L·row + col, row 0 at the top. Goal (L−1, L−1) (reward 1 on every step whose next state
is the goal, not absorbing); chairs (start cells, uniformly) at the other three corners; actions, slip and walls as
in :func:`clhf_exact.envs.frozen_lake.frozen_lake` (whose transition code, :func:`grid_transition`, is used here).

- ``constraints="one"`` (N = 1): one absorbing hole at the centre (⌊L/2⌋, ⌊L/2⌋); c(s, a, s') = danger_cost if
  s' is one of its four neighbours, safe_cost otherwise. ``lake(5)`` is exactly the paper's instance
  :func:`~clhf_exact.envs.frozen_lake.frozen_lake` (``tests/engine/test_scale.py`` checks it).
- ``constraints="two_holes"`` (N = 2): two absorbing holes at (⌊L/3⌋, ⌊2L/3⌋) and (⌊2L/3⌋, ⌊L/3⌋); c_n is
  danger_cost on entering a neighbour of hole n, safe_cost otherwise.
- ``constraints="moving"`` (N = 2): the centre hole's constraint plus a moving cost c_2(s, a, s') = +moving_cost
  for UP/DOWN/LEFT/RIGHT and −moving_cost for STAY (a trajectory violates it if it moves more often than it stays).

All costs and thresholds are exact (:class:`~clhf_exact.costs.Costs`); ν(τ) = 0 is safe.
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np

from clhf_exact._validation import (
    adopting,
    check_choice,
    check_delta,
    check_number,
    check_positive_int,
    rebroadcast,
    to_fraction,
)
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import Costs
from clhf_exact.envs.frozen_lake import _MOVES, ACTION_NAMES, STAY, grid_transition
from clhf_exact.mdp import FiniteMDP

CONSTRAINT_KINDS = ("one", "two_holes", "moving")
#: Peak bytes per entry of the ``(S, A, S)`` transition table while a lake is built (the one dense table: r and c
#: are stride-0 views of ``(1, A, S)`` tables). Measured (peak RSS, L = 40): 9.0 for every kind; rounded up.
BUILD_BYTES_PER_ENTRY = 12
#: Bytes per ``(a, s')`` entry and constraint: the cost table's floats and exact integers.
BUILD_BYTES_PER_COST_ENTRY = 16


def build_memory_estimate(size: int, n_constraints: int) -> int:
    """Peak bytes of :func:`lake` ``(size, ...)`` with N = ``n_constraints``: the dense ``(S, A, S)`` transition table
    and the ``(N, 1, A, S)`` costs, S = L²."""
    n_states, n_actions = size * size, len(ACTION_NAMES)
    return n_states * n_actions * (n_states * BUILD_BYTES_PER_ENTRY + n_constraints * BUILD_BYTES_PER_COST_ENTRY)


@dataclasses.dataclass(frozen=True, eq=False)
class LakeInstance:
    """An L×L lake built by :func:`lake`.

    Attributes:
        mdp: the :class:`FiniteMDP` (S = L², A = 5, H = horizon).
        costs: the exact :class:`Costs` ``(N, S, A, S)`` with thresholds θ ``(N,)``.
        delta: δ.
        size: L.
        holes: the absorbing hole states.
        danger: per constraint kind with holes, the sorted danger states of each hole (a tuple of tuples).
        goal: the goal state; chairs: the start states (sorted).
    """

    mdp: FiniteMDP
    costs: Costs
    delta: float
    size: int
    holes: tuple
    danger: tuple
    goal: int
    chairs: tuple

    def __post_init__(self) -> None:
        if not isinstance(self.mdp, FiniteMDP):
            raise TypeError(f"mdp: expected a FiniteMDP, got {type(self.mdp).__name__}")
        if not isinstance(self.costs, Costs):
            raise TypeError(f"costs: expected a clhf_exact.Costs, got {type(self.costs).__name__}")
        self.costs.check_compatible(self.mdp)
        object.__setattr__(self, "delta", check_delta(self.delta))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.size, self.size)

    @property
    def n_states(self) -> int:
        return self.mdp.n_states

    def __repr__(self) -> str:
        return f"LakeInstance(L={self.size}, {self.mdp!r}, {self.costs!r}, delta={self.delta})"


def _neighbours(cell: tuple[int, int], size: int) -> tuple[int, ...]:
    return tuple(
        sorted(
            (cell[0] + dr) * size + cell[1] + dc
            for dr, dc in _MOVES.values()
            if 0 <= cell[0] + dr < size and 0 <= cell[1] + dc < size
        )
    )


def lake(
    size: int,
    *,
    constraints: str = "one",
    horizon: int = 50,
    danger_cost: float | Fraction = 0.2,
    safe_cost: float | Fraction = -0.3,
    moving_cost: float | Fraction = Fraction(1, 10),
    threshold: float | Fraction = 0.0,
    delta: float = 0.1,
    slip: float = 1 / 3,
    goal_reward: float = 1.0,
    memory_budget: MemoryBudget = None,
) -> LakeInstance:
    """The L×L lake (see the module docstring).

    Args:
        size: L ≥ 5 (the holes' danger zones must not touch the corners).
        constraints: ``"one"``, ``"two_holes"`` or ``"moving"``.
        horizon: H.
        danger_cost, safe_cost: c on entering a danger zone, and otherwise; in [-1, 1], short rationals.
        moving_cost: the ± cost of ``"moving"``'s second constraint, in [-1, 1].
        threshold: θ, the same for every constraint.
        delta: δ ∈ (0, 1).
        slip: probability of each perpendicular move, in [0, 1/2].
        goal_reward: reward of every step whose next state is the goal.
        memory_budget: bytes (int, or a string like ``"2GB"``) the build may take; default
            :func:`clhf_exact.budget.memory_budget`. The transition table is dense ``(S, A, S)`` with S = L², so
            the size grows as L⁴ (:func:`build_memory_estimate`: about 0.3 GB at L = 50); past the budget the call
            refuses before allocating. The reward and cost tables repeat over s (they depend on (a, s') only) and
            are read-only stride-0 views of ``(1, A, S)`` tables.
    """
    size = check_positive_int("size", size, minimum=5)
    constraints = check_choice("constraints", constraints, CONSTRAINT_KINDS)
    horizon = check_positive_int("horizon", horizon)
    values = {}
    for name, value, low, high in (
        ("danger_cost", danger_cost, -1, 1),
        ("safe_cost", safe_cost, -1, 1),
        ("moving_cost", moving_cost, -1, 1),
        ("threshold", threshold, None, None),
    ):
        values[name] = to_fraction(name, value, low=low, high=high)
    delta = check_delta(delta)
    slip = check_number("slip", slip, 0, 0.5)
    goal_reward = check_number("goal_reward", goal_reward)
    n_constraints = 1 if constraints == "one" else 2
    check_within_budget(
        f"the {size}x{size} lake ({constraints!r}: N = {n_constraints}, a dense (S, A, S) transition table with "
        f"S = {size * size:,})",
        build_memory_estimate(size, n_constraints),
        memory_budget_bytes(memory_budget),
        advice="use a smaller size L",
    )

    n_states, n_actions = size * size, len(ACTION_NAMES)
    hole_cells: tuple[tuple[int, int], ...]
    if constraints == "two_holes":
        hole_cells = ((size // 3, 2 * size // 3), (2 * size // 3, size // 3))
    else:
        hole_cells = ((size // 2, size // 2),)
    holes = tuple(row * size + col for row, col in hole_cells)
    danger = tuple(_neighbours(cell, size) for cell in hole_cells)
    goal = n_states - 1
    chairs = (0, size - 1, (size - 1) * size)
    transition = grid_transition((size, size), holes, slip)
    # r and c depend on (a, s') only: (1, A, S) tables seen as (S, A, S) through stride-0 views (rebroadcast), a
    # fifth of the build's memory and none of its page faults.
    entering_goal = np.zeros((1, 1, n_states))
    entering_goal[..., goal] = goal_reward
    reward = rebroadcast(entering_goal, (n_states, n_actions, n_states))
    initial = np.zeros(n_states)
    initial[list(chairs)] = 1 / len(chairs)
    with adopting(initial, transition, reward):  # made here and handed over: no copies of the (S, A, S) tables
        mdp = FiniteMDP(initial, transition, reward, horizon)
    del transition, reward

    # Float tables on the exact grid k/D with denominator=D: exact, and fast to read for large S.
    scale = int(np.lcm.reduce([value.denominator for value in values.values()]))
    by_action_and_next = np.empty((n_constraints, 1, n_actions, n_states))
    for n, zone in enumerate(danger):
        by_action_and_next[n] = float(values["safe_cost"])
        by_action_and_next[n][:, :, list(zone)] = float(values["danger_cost"])
    if constraints == "moving":
        by_action_and_next[-1] = float(values["moving_cost"])
        by_action_and_next[-1][:, STAY, :] = -float(values["moving_cost"])
    tables = rebroadcast(by_action_and_next, (n_constraints, n_states, n_actions, n_states))
    thresholds = np.full(n_constraints, float(values["threshold"]))
    with adopting(tables):
        costs = Costs(tables, thresholds, denominator=scale)
    del tables
    return LakeInstance(mdp, costs, delta, size, holes, danger, goal, chairs)
