"""Finite MDPs from Gymnasium toy-text environments (FrozenLake, CliffWalking, Taxi, ...).

These environments publish their dynamics as ``env.unwrapped.P``: ``P[s][a]`` is a list of
``(probability, next_state, reward, terminated)`` tuples, and their start distribution as
``env.unwrapped.initial_state_distrib``. A :class:`~clhf_exact.mdp.FiniteMDP` has no notion of an episode
ending early, so a terminating transition is routed into an **absorbing** state (every action stays there
with reward 0): then the trajectory of length H of the MDP, stopped at its first absorbing state, is the
Gymnasium episode, and every quantity of the episode (return, reaching probabilities) is preserved.

Index mapping (see :class:`ToyTextTables`):

- indices ``0 .. S_gym - 1`` are Gymnasium's own states;
- a state reached *only* by terminating transitions (and not a start state) is made absorbing in place;
- a state reached by terminating transitions *and* by non-terminating ones (or starting there) keeps its
  Gymnasium dynamics, and its terminating arrivals go to an extra absorbing copy appended after
  ``S_gym - 1``, in increasing order of the Gymnasium state they copy.

Duplicated ``(next_state, terminated)`` entries of one ``P[s][a]`` are merged: probabilities add, and the
reward becomes the probability-weighted mean of the merged rewards (r(s, a, s') is a function of the
triple here, so only its conditional mean can be kept; expected returns are unchanged).
"""

from __future__ import annotations

import dataclasses
import numbers
from fractions import Fraction
from typing import TYPE_CHECKING, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._gymnasium_tables import ToyTextTables, episode_horizon, gymnasium_tables
from clhf_exact._validation import as_index_array, check_real_array
from clhf_exact.mdp import FiniteMDP

if TYPE_CHECKING:
    import gymnasium

    from clhf_exact.costs import Costs, ThresholdsLike


def mdp_from_gymnasium(env: gymnasium.Env, horizon: int | None = None) -> FiniteMDP:
    """The :class:`FiniteMDP` of a Gymnasium toy-text environment (see the module docstring).

    Args:
        env: e.g. ``gymnasium.make("FrozenLake-v1")``; its ``unwrapped`` tables are read.
        horizon: H; default the environment's ``spec.max_episode_steps``, the step limit of its
            ``TimeLimit`` wrapper, else ``env.unwrapped.horizon`` if it has one. Environments without either
            (CliffWalking) need it given.

    :func:`gymnasium_mdp` returns the same MDP together with the index mapping and cost helpers.
    """
    return _mdp_and_tables(env, horizon)[0]


def _mdp_and_tables(env, horizon: int | None) -> tuple[FiniteMDP, ToyTextTables]:
    horizon = episode_horizon(env, horizon)
    tables = gymnasium_tables(env)
    return FiniteMDP(tables.initial, tables.transition, tables.reward, horizon), tables


@dataclasses.dataclass(frozen=True, eq=False)
class GymnasiumMDP:
    """A Gymnasium toy-text environment as a :class:`FiniteMDP` together with its index mapping.

    Built by :func:`gymnasium_mdp`. The MDP has S = S_gym + (absorbing copies) states (Taxi: 500 → 504), so cost
    tables written in Gymnasium's indexing ``(S_gym, A, S_gym)`` must be lifted to ``(S, A, S)``: :meth:`lift`
    and :meth:`lift_costs` do it, and :meth:`entering`, :meth:`reward_below` and :meth:`taking` build the common
    costs directly in the MDP's indexing. Every cost here is zero on the steps out of an absorbing state: they come
    after the Gymnasium episode has ended, so the cumulative cost of the H-step trajectory is the episode's.

    Attributes:
        mdp: the :class:`FiniteMDP`.
        tables: the :class:`ToyTextTables` (``gym_state`` ``(S,)``: the Gymnasium state of each MDP state;
            ``terminal_index`` ``(S_gym,)``; ``absorbing`` ``(S,)``).
    """

    mdp: FiniteMDP
    tables: ToyTextTables

    def __post_init__(self) -> None:
        if not isinstance(self.mdp, FiniteMDP):
            raise TypeError(f"mdp: expected a FiniteMDP, got {type(self.mdp).__name__}")
        if not isinstance(self.tables, ToyTextTables) or self.tables.gym_state.shape != (self.mdp.n_states,):
            raise ValueError(f"tables: expected the ToyTextTables of this MDP (S = {self.mdp.n_states})")

    @property
    def n_gym_states(self) -> int:
        """S_gym, the number of Gymnasium states."""
        return self.tables.n_gym_states

    @property
    def gym_state(self) -> np.ndarray:
        """int64 ``(S,)``: the Gymnasium state each MDP state stands for."""
        return self.tables.gym_state

    def index(self, observations: npt.ArrayLike, terminated: npt.ArrayLike = False) -> np.ndarray:
        """MDP states of Gymnasium observations (see :meth:`ToyTextTables.index`)."""
        return self.tables.index(observations, terminated)

    def _live(self) -> np.ndarray:
        """Boolean ``(S, 1, 1)``: steps out of non-absorbing states (those inside a Gymnasium episode)."""
        return ~self.tables.absorbing[:, None, None]

    def _table(self, mask: np.ndarray, cost) -> np.ndarray:
        """``(S, A, S)`` float: ``cost`` where ``mask`` (broadcast) holds on a step inside an episode, else 0."""
        if isinstance(cost, (bool, np.bool_)) or not isinstance(cost, (numbers.Real, np.integer, np.floating)):
            raise ValueError(f"cost: expected a real number, got {cost!r}")
        shape = (self.mdp.n_states, self.mdp.n_actions, self.mdp.n_states)
        return np.where(np.broadcast_to(self._live() & mask, shape), float(cost), 0.0)

    def lift(self, values: npt.ArrayLike) -> np.ndarray:
        """A cost table in Gymnasium's indexing, ``(S_gym, A, S_gym)`` or ``(N, S_gym, A, S_gym)``, on the MDP's states.

        c(s, a, s') = c_gym(gym_state[s], a, gym_state[s']) for s not absorbing, 0 for s absorbing. Returns
        ``(S, A, S)`` or ``(N, S, A, S)``: floats, or an object array if ``values`` holds ``Fraction`` s.
        """
        check_real_array("values", values)
        exact = _holds_fractions(values)
        array = np.asarray(values, dtype=object if exact else np.float64)
        n_gym, n_actions = self.n_gym_states, self.mdp.n_actions
        single = array.ndim == 3
        stacked = array[None] if single else array
        if stacked.ndim != 4 or stacked.shape[1:] != (n_gym, n_actions, n_gym):
            raise ValueError(
                f"values: expected Gymnasium-indexed costs of shape (S_gym, A, S_gym) = "
                f"{(n_gym, n_actions, n_gym)} or (N, S_gym, A, S_gym), got {array.shape}"
            )
        states = self.gym_state
        lifted = stacked[:, states[:, None, None], np.arange(n_actions)[None, :, None], states[None, None, :]]
        lifted = np.where(self._live()[None], lifted, 0)
        if not exact:
            lifted = lifted.astype(np.float64)
        return lifted[0] if single else lifted

    def lift_costs(
        self,
        values: npt.ArrayLike,
        thresholds: ThresholdsLike | None = None,
        *,
        bounded: bool = True,
        denominator: int | None = None,
    ) -> Costs:
        """:class:`~clhf_exact.costs.Costs` on the MDP from Gymnasium-indexed ``values`` ``(N, S_gym, A, S_gym)``
        (or ``(S_gym, A, S_gym)``, N = 1) and thresholds θ ``(N,)``."""
        from clhf_exact.costs import Costs

        lifted = self.lift(values)
        stacked = lifted[None] if lifted.ndim == 3 else lifted
        # Costs reads any array-like θ; its field is typed as the array it stores.
        costs = Costs(stacked, cast("np.ndarray | None", thresholds), bounded=bounded, denominator=denominator)
        costs.check_compatible(self.mdp)
        return costs

    def entering(self, states: npt.ArrayLike, cost: float | Fraction = 1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every step into one of the Gymnasium ``states`` (absorbing copies included)."""
        targets = as_index_array("states", states, self.n_gym_states).reshape(-1)
        into = np.isin(self.gym_state, targets)
        return self._table(into[None, None, :], cost)

    def reward_below(self, threshold: float, cost: float | Fraction = 1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every valid step whose reward r(s, a, s') is below ``threshold``.

        E.g. Taxi's illegal pick-up/drop-off (reward −10) is ``reward_below(-1)``, CliffWalking's cliff (−100)
        ``reward_below(-1)``. The reward is the MDP's (duplicated tuples merged, see the module docstring).
        """
        threshold = float(threshold)
        below = self.mdp.valid & (self.mdp.reward < threshold)
        return self._table(below, cost)

    def taking(self, actions: npt.ArrayLike, cost: float | Fraction = 1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every step that takes one of ``actions``."""
        chosen = as_index_array("actions", actions, self.mdp.n_actions).reshape(-1)
        taken = np.isin(np.arange(self.mdp.n_actions), chosen)
        return self._table(taken[None, :, None], cost)

    def costs(
        self,
        tables: npt.ArrayLike,
        thresholds: ThresholdsLike | None = None,
        *,
        bounded: bool = True,
        denominator: int | None = None,
    ) -> Costs:
        """:class:`~clhf_exact.costs.Costs` from MDP-indexed tables: a list of N ``(S, A, S)`` (e.g. from
        :meth:`entering`, :meth:`reward_below`, :meth:`taking`) or one ``(N, S, A, S)``, with θ ``(N,)``."""
        from clhf_exact.costs import Costs

        shape = (self.mdp.n_states, self.mdp.n_actions, self.mdp.n_states)
        if isinstance(tables, (list, tuple)):
            for n, table in enumerate(tables):
                if np.shape(table) != shape:
                    raise ValueError(
                        f"tables[{n}]: expected the MDP's shape (S, A, S) = {shape}, got "
                        f"{np.shape(table)}; lift Gymnasium-indexed tables with lift() first"
                    )
            stacked = np.stack([np.asarray(table) for table in tables])
        else:
            stacked = np.asarray(tables)
        if stacked.ndim == 3:
            stacked = stacked[None]
        # Costs reads any array-like θ; its field is typed as the array it stores.
        costs = Costs(stacked, cast("np.ndarray | None", thresholds), bounded=bounded, denominator=denominator)
        costs.check_compatible(self.mdp)
        return costs

    def __repr__(self) -> str:
        return f"GymnasiumMDP({self.mdp!r}, S_gym={self.n_gym_states})"


def _holds_fractions(values) -> bool:
    if isinstance(values, np.ndarray) and values.dtype != object:
        return False
    return any(isinstance(v, Fraction) for v in np.asarray(values, dtype=object).reshape(-1))


def gymnasium_mdp(env: gymnasium.Env, horizon: int | None = None) -> GymnasiumMDP:
    """The MDP of a Gymnasium toy-text environment *with* its index mapping (see :class:`GymnasiumMDP`).

    ``gymnasium_mdp(env).mdp`` is ``FiniteMDP.from_gymnasium(env)``; ``horizon`` as in :func:`mdp_from_gymnasium`.
    """
    return GymnasiumMDP(*_mdp_and_tables(env, horizon))
