"""The paper's modified 5×5 FrozenLake (Section 6.1), with the details docs/design.md fixes.

Cell (row, col) is state 5·row + col, row 0 at the top. The hole (2, 2) is absorbing; its four neighbours
(1, 2), (3, 2), (2, 1), (2, 3) are danger zones; the goal (4, 4) is *not* absorbing and pays reward 1 on
every step whose next state is the goal (so STAY there keeps collecting); the chairs (0, 0), (0, 4), (4, 0)
are the start cells, uniformly. Actions 0 UP, 1 DOWN, 2 LEFT, 3 RIGHT, 4 STAY: STAY stays with probability
1, any other action moves in its direction with probability 1 − 2·slip and to each perpendicular direction
with probability slip (slip = 1/3 in the paper); a move into the outer wall stays in place. The single true
cost is c(s, a, s') = danger_cost if s' is a danger zone, safe_cost otherwise (θ = threshold).

With the paper's values a trajectory violates iff it enters danger zones on more than 30 of its H = 50
steps (0.2·d − 0.3·(50 − d) > 0 ⟺ d > 30): the constraint only bites on policies that linger by the hole.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from fractions import Fraction
from typing import Any

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_delta, check_mdp, check_number, check_positive_int, to_fraction
from clhf_exact.costs import Costs
from clhf_exact.mdp import FiniteMDP

SHAPE = (5, 5)
HOLE_CELL = (2, 2)
GOAL_CELL = (4, 4)
CHAIR_CELLS = ((0, 0), (0, 4), (4, 0))

UP, DOWN, LEFT, RIGHT, STAY = range(5)
ACTION_NAMES = ("UP", "DOWN", "LEFT", "RIGHT", "STAY")
#: (row, col) displacement of each moving action.
_MOVES = {UP: (-1, 0), DOWN: (1, 0), LEFT: (0, -1), RIGHT: (0, 1)}
#: The two directions perpendicular to each moving action ("to the left or right of" it, Section 6.1).
_PERPENDICULAR = {UP: (LEFT, RIGHT), DOWN: (LEFT, RIGHT), LEFT: (UP, DOWN), RIGHT: (UP, DOWN)}


def _index(cell: tuple[int, int]) -> int:
    return cell[0] * SHAPE[1] + cell[1]


HOLE = _index(HOLE_CELL)
GOAL = _index(GOAL_CELL)
DANGER = tuple(sorted(_index((HOLE_CELL[0] + dr, HOLE_CELL[1] + dc)) for dr, dc in _MOVES.values()))
CHAIRS = tuple(sorted(_index(cell) for cell in CHAIR_CELLS))


@dataclasses.dataclass(frozen=True, eq=False)
class FrozenLakeInstance:
    """One parameterisation of the paper's FrozenLake, built by :func:`frozen_lake`.

    Attributes:
        mdp: the :class:`FiniteMDP` (S = 25, A = 5, H = horizon).
        costs: the exact :class:`Costs`: the true cost c(s, a, s') (``costs.values``, float ``(1, S, A, S)``) *and*
            its threshold θ (``costs.thresholds``, ``(1,)``). Pass this object, not ``costs.values``, wherever costs
            are expected: a bare array means θ = 0.
        delta: δ, the admissible violation probability.

    The layout is fixed: ``shape`` ``(5, 5)``; ``hole``, ``goal`` state indices; ``danger``, ``chairs``
    sorted tuples of state indices.
    """

    mdp: FiniteMDP
    costs: Costs
    delta: float

    def __post_init__(self) -> None:
        check_mdp(self.mdp)
        if not isinstance(self.costs, Costs):
            raise TypeError(
                f"costs: expected a clhf_exact.Costs (with its thresholds), got {type(self.costs).__name__}"
            )
        self.costs.check_compatible(self.mdp)
        object.__setattr__(self, "delta", check_delta(self.delta))

    @property
    def shape(self) -> tuple[int, int]:
        return SHAPE

    @property
    def hole(self) -> int:
        return HOLE

    @property
    def danger(self) -> tuple[int, ...]:
        return DANGER

    @property
    def goal(self) -> int:
        return GOAL

    @property
    def chairs(self) -> tuple[int, ...]:
        return CHAIRS

    @property
    def n_states(self) -> int:
        return self.mdp.n_states

    @property
    def action_names(self) -> tuple[str, ...]:
        return ACTION_NAMES

    def state(self, row: int, col: int) -> int:
        """The state index of cell (row, col)."""
        for name, value, size in (("row", row, self.shape[0]), ("col", col, self.shape[1])):
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 0 <= value < size:
                raise ValueError(f"{name}: expected an integer in [0, {size}), got {value!r}")
        return int(row) * self.shape[1] + int(col)

    def cell(self, state: int) -> tuple[int, int]:
        """The (row, col) of a state index."""
        size = self.shape[0] * self.shape[1]
        if isinstance(state, (bool, np.bool_)) or not isinstance(state, (int, np.integer)) or not 0 <= state < size:
            raise ValueError(f"state: expected an integer in [0, {size}), got {state!r}")
        return divmod(int(state), self.shape[1])

    def render_values(self, values: npt.ArrayLike) -> np.ndarray:
        """Lay per-state values ``(S,)`` out on the grid: a ``(5, 5)`` array indexed ``[row, col]``."""
        array = np.asarray(values)
        if array.shape != (self.n_states,):
            raise ValueError(f"values: expected shape ({self.n_states},), got {array.shape}")
        return array.reshape(self.shape).copy()

    def __repr__(self) -> str:
        return f"FrozenLakeInstance({self.mdp!r}, {self.costs!r}, delta={self.delta})"

    def cell_kinds(self) -> np.ndarray:
        """A ``(5, 5)`` array of labels "hole", "danger", "goal", "chair" or "" for plotting the grid."""
        kinds = np.full(self.n_states, "", dtype=object)
        kinds[list(self.danger)] = "danger"
        kinds[list(self.chairs)] = "chair"
        kinds[self.hole] = "hole"
        kinds[self.goal] = "goal"
        return kinds.reshape(self.shape)


def grid_transition(shape: tuple[int, int], holes: Iterable[int], slip: float) -> np.ndarray:
    """P(s' | s, a) ``(S, A, S)`` of the slippery grid ``shape`` = (rows, cols), S = rows · cols, A = 5.

    STAY stays with probability 1; a moving action goes its way with probability 1 − 2·slip and to each
    perpendicular direction with probability slip; a move into the outer wall stays in place; every state of
    ``holes`` is absorbing. Shared by :func:`frozen_lake` and the L×L lakes of :mod:`clhf_exact.envs.lakes`.
    """
    n_rows, n_cols = shape
    n_states, n_actions = n_rows * n_cols, len(ACTION_NAMES)
    transition = np.zeros((n_states, n_actions, n_states))
    rows, cols = np.divmod(np.arange(n_states), n_cols)

    def destination(direction: int) -> np.ndarray:
        d_row, d_col = _MOVES[direction]
        # A move into the outer wall leaves the agent in place (docs/design.md).
        new_rows, new_cols = rows + d_row, cols + d_col
        inside = (new_rows >= 0) & (new_rows < n_rows) & (new_cols >= 0) & (new_cols < n_cols)
        return np.where(inside, new_rows * n_cols + new_cols, np.arange(n_states))

    every_state = np.arange(n_states)
    for action, (first, second) in _PERPENDICULAR.items():
        for direction, probability in ((action, 1 - 2 * slip), (first, slip), (second, slip)):
            # numpy's stubs take no tuple of index arrays mixed with an int, which ufunc.at accepts.
            np.add.at(transition, (every_state, action, destination(direction)), probability)  # type: ignore[arg-type]
    transition[every_state, STAY, every_state] = 1.0
    for hole in holes:
        transition[hole] = 0.0
        transition[hole, :, hole] = 1.0
    return transition


def frozen_lake(
    *,
    horizon: int = 50,
    danger_cost: float | Fraction = 0.2,
    safe_cost: float | Fraction = -0.3,
    threshold: float | Fraction = 0.0,
    delta: float = 0.1,
    slip: float = 1 / 3,
    goal_reward: float = 1.0,
) -> FrozenLakeInstance:
    """The paper's modified FrozenLake (see the module docstring).

    Args:
        horizon: H.
        danger_cost: c(s, a, s') when s' is a danger zone; in [-1, 1] (Definition 3).
        safe_cost: c(s, a, s') otherwise; in [-1, 1].
        threshold: θ of the single constraint (0 in Definition 3).
        delta: δ ∈ (0, 1).
        slip: probability of moving to each direction perpendicular to the chosen one, in [0, 1/2]; the
            chosen direction gets 1 − 2·slip.
        goal_reward: reward of every step whose next state is the goal.

    Costs and threshold may be floats that are short rationals (0.2, -0.3) or :class:`fractions.Fraction`;
    they are kept exactly in ``costs``.
    """
    horizon = check_positive_int("horizon", horizon)
    # Read exactly (a float that is no short rational raises, naming the argument: ties must be exact); the values
    # themselves are kept, so that a float cost stays the float the caller gave.
    to_fraction("danger_cost", danger_cost, low=-1, high=1)
    to_fraction("safe_cost", safe_cost, low=-1, high=1)
    to_fraction("threshold", threshold)
    delta = check_delta(delta)
    slip = check_number("slip", slip, 0, 0.5)
    goal_reward = check_number("goal_reward", goal_reward)

    n_states, n_actions = SHAPE[0] * SHAPE[1], len(ACTION_NAMES)
    transition = grid_transition(SHAPE, (HOLE,), slip)

    reward = np.zeros((n_states, n_actions, n_states))
    reward[:, :, GOAL] = goal_reward
    initial = np.zeros(n_states)
    initial[list(CHAIRS)] = 1 / len(CHAIR_CELLS)
    mdp = FiniteMDP(initial, transition, reward, horizon)

    is_danger = np.zeros(n_states, dtype=bool)
    is_danger[list(DANGER)] = True
    # Object entries keep Fraction arguments exact; float arguments give a float array. numpy's stubs take no
    # Fraction, which np.where stores as an object.
    exact_costs = np.where(np.broadcast_to(is_danger, (1, n_states, n_actions, n_states)), danger_cost, safe_cost)  # type: ignore[arg-type]
    costs = Costs(exact_costs, np.array([threshold], dtype=object if isinstance(threshold, Fraction) else None))
    return FrozenLakeInstance(mdp=mdp, costs=costs, delta=delta)


#: Named parameterisations of :func:`frozen_lake`. ``"paper"`` is Section 6.1 as specified, where the chance
#: constraint never binds (a trajectory violates only after more than 30 steps in danger zones). ``"binding"``
#: changes one number, the safe-step cost −0.3 → −0.02: the largest-magnitude value on the grid −0.30, −0.29, ...,
#: 0.00 for which the C-CMDP optimum at δ = 0.1 falls below the unconstrained optimum (a trajectory then violates
#: after 5 danger steps); `clhf-exact check` recomputes that search ("Section 6.1" row).
FROZEN_LAKE_VARIANTS = {
    "paper": {},
    "binding": {"safe_cost": Fraction(-1, 50)},
}


def frozen_lake_variant(name: str, **overrides: Any) -> FrozenLakeInstance:
    """The named FrozenLake :data:`FROZEN_LAKE_VARIANTS` ``[name]``, with optional further keyword overrides."""
    if name not in FROZEN_LAKE_VARIANTS:
        raise ValueError(f"name: expected one of {sorted(FROZEN_LAKE_VARIANTS)}, got {name!r}")
    return frozen_lake(**{**FROZEN_LAKE_VARIANTS[name], **overrides})
