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
import math
import numbers
from fractions import Fraction

import numpy as np

from clhf_exact._validation import (
    PROBABILITY_ATOL,
    are_probability_rows,
    as_float_array,
    as_index_array,
    check_real_array,
)
from clhf_exact.mdp import FiniteMDP


@dataclasses.dataclass(frozen=True, eq=False)
class ToyTextTables:
    """The arrays of a toy-text environment with terminal transitions routed to absorbing states.

    Attributes:
        initial: ``(S,)`` start distribution (zero on the absorbing copies).
        transition: ``(S, A, S)``.
        reward: ``(S, A, S)``.
        absorbing: bool ``(S,)``, the states made absorbing (every action stays, reward 0).
        gym_state: int64 ``(S,)``, the Gymnasium state each index stands for.
        terminal_index: int64 ``(S_gym,)``, the absorbing index that a terminating transition into each
            Gymnasium state leads to (the state itself or its copy); -1 if no transition terminates there.

    Here S = S_gym + the number of absorbing copies. All arrays are read-only.
    """

    initial: np.ndarray
    transition: np.ndarray
    reward: np.ndarray
    absorbing: np.ndarray
    gym_state: np.ndarray
    terminal_index: np.ndarray

    @property
    def n_gym_states(self) -> int:
        return int(self.terminal_index.shape[0])

    def index(self, observations, terminated) -> np.ndarray:
        """MDP state indices of Gymnasium observations, given whether the step into each one terminated.

        Args:
            observations: int array ``(K,)`` (or a scalar) of Gymnasium states.
            terminated: bool array of the same shape, the ``terminated`` flag of the step that led there
                (``False`` for an observation returned by ``reset``).
        """
        observations = np.asarray(observations, dtype=np.int64)
        terminated = np.broadcast_to(np.asarray(terminated, dtype=bool), observations.shape)
        if np.any((observations < 0) | (observations >= self.n_gym_states)):
            raise ValueError(
                f"observations: expected Gymnasium states in [0, {self.n_gym_states}), "
                f"got values from {observations.min()} to {observations.max()}"
            )
        mapped = np.where(terminated, self.terminal_index[observations], observations)
        if np.any(mapped < 0):
            bad = int(observations[mapped < 0].reshape(-1)[0])
            raise ValueError(f"terminated: no transition of this environment terminates in state {bad}, got terminated=True")
        return mapped


def _is_real(value) -> bool:
    """A Python or numpy real number that is not a bool (``True`` is not a probability or a reward)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _read_row(row, where: str, n_gym: int) -> list[tuple[float, int, float, bool]]:
    """The validated ``(p, next_state, reward, terminated)`` tuples of one ``P[s][a]`` (named ``where``)."""
    if not isinstance(row, (list, tuple)) or len(row) == 0:
        raise ValueError(f"{where}: expected a non-empty list of (probability, next_state, reward, terminated) "
                         f"tuples, got {row!r}")
    entries = []
    for entry in row:
        if not isinstance(entry, (list, tuple)) or len(entry) != 4:
            raise ValueError(f"{where}: expected (probability, next_state, reward, terminated) tuples, got {entry!r}")
        prob, next_state, reward, terminated = entry
        if not _is_real(prob) or not 0.0 <= prob <= 1.0:  # also False for NaN
            raise ValueError(f"{where}: expected probabilities in [0, 1], got {prob!r} in {entry!r}")
        # Only true integers: a float 1.7 (or 1.0) next state is a bug in the table, not a state to round to.
        if isinstance(next_state, (bool, np.bool_)) or not isinstance(next_state, (int, np.integer)):
            raise ValueError(f"{where}: expected an integer next state, got {next_state!r} "
                             f"({type(next_state).__name__}) in {entry!r}")
        if not 0 <= next_state < n_gym:
            raise ValueError(f"{where}: expected next states in [0, {n_gym}), got {next_state!r} in {entry!r}")
        if not _is_real(reward) or not np.isfinite(reward):
            raise ValueError(f"{where}: expected a finite real reward, got {reward!r} in {entry!r}")
        if not isinstance(terminated, (bool, np.bool_)):
            raise ValueError(f"{where}: expected a bool terminated flag, got {terminated!r} in {entry!r}")
        entries.append((float(prob), int(next_state), float(reward), bool(terminated)))
    # Merging duplicates adds their probabilities, so the row sum is the sum of the listed ones.
    total = math.fsum(prob for prob, _, _, _ in entries)
    if abs(total - 1.0) > PROBABILITY_ATOL:
        raise ValueError(f"{where}: expected probabilities summing to 1 (within {PROBABILITY_ATOL:g}), got sum "
                         f"{total!r} of {[prob for prob, _, _, _ in entries]}")
    return entries


def _check_space(env, unwrapped, space: str, expected: int, what: str) -> None:
    """If the env has a discrete ``space`` (``observation_space``/``action_space``), its ``n`` must match P."""
    n = getattr(getattr(unwrapped, space, getattr(env, space, None)), "n", None)
    if n is not None and (not isinstance(n, (int, np.integer)) or int(n) != expected):
        raise ValueError(f"env.unwrapped.{space}.n: expected {expected} ({what} of env.unwrapped.P), got {n!r}")


def gymnasium_tables(env) -> ToyTextTables:
    """Read ``env.unwrapped.P`` and ``initial_state_distrib`` into :class:`ToyTextTables`.

    Every tuple is checked, and a bad one raises ``ValueError`` naming ``env.unwrapped.P[s][a]`` and the value:
    probabilities must be reals in [0, 1] (no NaN, inf, bool or string) summing to 1 per ``P[s][a]``; next
    states integers (not floats or bools) in [0, S_gym); rewards finite reals; ``terminated`` a bool. The start
    distribution must be finite, non-negative and sum to 1; ``observation_space.n``/``action_space.n``, when the
    env has them, must match the table.
    """
    unwrapped = getattr(env, "unwrapped", env)
    table = getattr(unwrapped, "P", None)
    start = getattr(unwrapped, "initial_state_distrib", None)
    if not isinstance(table, dict) or start is None:
        raise ValueError(
            "env: expected a Gymnasium toy-text environment with tables env.unwrapped.P and "
            f"env.unwrapped.initial_state_distrib, got {type(unwrapped).__name__}"
        )
    n_gym = len(table)
    if n_gym == 0 or set(table) != set(range(n_gym)):
        raise ValueError(f"env.unwrapped.P: expected state keys 0..S-1 with S >= 1, got {list(table)[:5]}...")
    if not all(isinstance(table[s], dict) for s in range(n_gym)):
        bad = next(s for s in range(n_gym) if not isinstance(table[s], dict))
        raise ValueError(f"env.unwrapped.P[{bad}]: expected a dict of actions, got {type(table[bad]).__name__}")
    n_actions = len(table[0])
    for s in range(n_gym):
        if n_actions == 0 or set(table[s]) != set(range(n_actions)):
            raise ValueError(f"env.unwrapped.P[{s}]: expected action keys 0..A-1 with A = {n_actions} >= 1 (as "
                             f"for state 0), got {list(table[s])[:5]}")
    _check_space(env, unwrapped, "observation_space", n_gym, "the number of states")
    _check_space(env, unwrapped, "action_space", n_actions, "the number of actions")
    start = as_float_array("env.unwrapped.initial_state_distrib", start, (n_gym,))
    if not are_probability_rows(start):
        raise ValueError(f"env.unwrapped.initial_state_distrib: expected non-negative probabilities summing to 1, "
                         f"got minimum {start.min()!r} and sum {math.fsum(start)!r}")

    # One flat record per tuple of P; the loop only reads Python objects, the rest is array work.
    records = np.array(
        [
            (s, a, *entry)
            for s in range(n_gym)
            for a in range(n_actions)
            for entry in _read_row(table[s][a], f"env.unwrapped.P[{s}][{a}]", n_gym)
        ],
        dtype=[("s", np.int64), ("a", np.int64), ("p", np.float64), ("next", np.int64), ("r", np.float64), ("t", bool)],
    )
    # Zero-probability entries cannot happen, so they must not decide what a state is reached by.
    records = records[records["p"] > 0]
    source, action, prob, target, rew, term = (records[field] for field in records.dtype.names)

    reached_terminating = np.zeros(n_gym, dtype=bool)
    reached_terminating[target[term]] = True
    reached_otherwise = start > 0
    reached_otherwise[target[~term]] = True
    in_place = reached_terminating & ~reached_otherwise
    copied = np.nonzero(reached_terminating & reached_otherwise)[0]
    n_states = n_gym + len(copied)

    terminal_index = np.full(n_gym, -1, dtype=np.int64)
    terminal_index[in_place] = np.nonzero(in_place)[0]
    terminal_index[copied] = n_gym + np.arange(len(copied))
    destination = np.where(term, terminal_index[target], target)

    transition = np.zeros((n_states, n_actions, n_states))
    weighted_reward = np.zeros((n_states, n_actions, n_states))
    np.add.at(transition, (source, action, destination), prob)
    np.add.at(weighted_reward, (source, action, destination), prob * rew)
    reward = np.divide(weighted_reward, transition, out=np.zeros_like(transition), where=transition > 0)

    absorbing = np.zeros(n_states, dtype=bool)
    absorbing[terminal_index[terminal_index >= 0]] = True
    transition[absorbing] = 0.0
    reward[absorbing] = 0.0
    absorbing_states = np.nonzero(absorbing)[0]
    transition[absorbing_states, :, absorbing_states] = 1.0

    initial = np.zeros(n_states)
    initial[:n_gym] = start
    gym_state = np.concatenate([np.arange(n_gym), copied]).astype(np.int64)
    for array in (initial, transition, reward, absorbing, gym_state, terminal_index):
        array.setflags(write=False)
    return ToyTextTables(initial, transition, reward, absorbing, gym_state, terminal_index)


def mdp_from_gymnasium(env, horizon: int | None = None) -> FiniteMDP:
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
    if horizon is None:
        spec = getattr(env, "spec", None)
        horizon = getattr(spec, "max_episode_steps", None)
        if horizon is None:
            # Environments that truncate themselves (clhf_exact.envs.gym_register) say their H.
            horizon = getattr(getattr(env, "unwrapped", env), "horizon", None)
        if horizon is None:
            name = getattr(spec, "id", type(getattr(env, "unwrapped", env)).__name__)
            raise ValueError(
                f"horizon: expected an integer H >= 1, got None and environment {name} has no "
                "spec.max_episode_steps to default to; pass horizon=H"
            )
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

    def index(self, observations, terminated=False) -> np.ndarray:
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

    def lift(self, values) -> np.ndarray:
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
            raise ValueError(f"values: expected Gymnasium-indexed costs of shape (S_gym, A, S_gym) = "
                             f"{(n_gym, n_actions, n_gym)} or (N, S_gym, A, S_gym), got {array.shape}")
        states = self.gym_state
        lifted = stacked[:, states[:, None, None], np.arange(n_actions)[None, :, None], states[None, None, :]]
        lifted = np.where(self._live()[None], lifted, 0)
        if not exact:
            lifted = lifted.astype(np.float64)
        return lifted[0] if single else lifted

    def lift_costs(self, values, thresholds=None, *, bounded: bool = True, denominator: int | None = None):
        """:class:`~clhf_exact.costs.Costs` on the MDP from Gymnasium-indexed ``values`` ``(N, S_gym, A, S_gym)``
        (or ``(S_gym, A, S_gym)``, N = 1) and thresholds θ ``(N,)``."""
        from clhf_exact.costs import Costs

        lifted = self.lift(values)
        stacked = lifted[None] if lifted.ndim == 3 else lifted
        costs = Costs(stacked, thresholds, bounded=bounded, denominator=denominator)
        costs.check_compatible(self.mdp)
        return costs

    def entering(self, states, cost=1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every step into one of the Gymnasium ``states`` (absorbing copies included)."""
        targets = as_index_array("states", states, self.n_gym_states).reshape(-1)
        into = np.isin(self.gym_state, targets)
        return self._table(into[None, None, :], cost)

    def reward_below(self, threshold, cost=1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every valid step whose reward r(s, a, s') is below ``threshold``.

        E.g. Taxi's illegal pick-up/drop-off (reward −10) is ``reward_below(-1)``, CliffWalking's cliff (−100)
        ``reward_below(-1)``. The reward is the MDP's (duplicated tuples merged, see the module docstring).
        """
        threshold = float(threshold)
        below = self.mdp.valid & (self.mdp.reward < threshold)
        return self._table(below, cost)

    def taking(self, actions, cost=1.0) -> np.ndarray:
        """``(S, A, S)``: ``cost`` on every step that takes one of ``actions``."""
        chosen = as_index_array("actions", actions, self.mdp.n_actions).reshape(-1)
        taken = np.isin(np.arange(self.mdp.n_actions), chosen)
        return self._table(taken[None, :, None], cost)

    def costs(self, tables, thresholds=None, *, bounded: bool = True, denominator: int | None = None):
        """:class:`~clhf_exact.costs.Costs` from MDP-indexed tables: a list of N ``(S, A, S)`` (e.g. from
        :meth:`entering`, :meth:`reward_below`, :meth:`taking`) or one ``(N, S, A, S)``, with θ ``(N,)``."""
        from clhf_exact.costs import Costs

        shape = (self.mdp.n_states, self.mdp.n_actions, self.mdp.n_states)
        if isinstance(tables, (list, tuple)):
            for n, table in enumerate(tables):
                if np.shape(table) != shape:
                    raise ValueError(f"tables[{n}]: expected the MDP's shape (S, A, S) = {shape}, got "
                                     f"{np.shape(table)}; lift Gymnasium-indexed tables with lift() first")
            stacked = np.stack([np.asarray(table) for table in tables])
        else:
            stacked = np.asarray(tables)
        if stacked.ndim == 3:
            stacked = stacked[None]
        costs = Costs(stacked, thresholds, bounded=bounded, denominator=denominator)
        costs.check_compatible(self.mdp)
        return costs

    def __repr__(self) -> str:
        return f"GymnasiumMDP({self.mdp!r}, S_gym={self.n_gym_states})"


def _holds_fractions(values) -> bool:
    if isinstance(values, np.ndarray) and values.dtype != object:
        return False
    return any(isinstance(v, Fraction) for v in np.asarray(values, dtype=object).reshape(-1))


def gymnasium_mdp(env, horizon: int | None = None) -> GymnasiumMDP:
    """The MDP of a Gymnasium toy-text environment *with* its index mapping (see :class:`GymnasiumMDP`).

    ``gymnasium_mdp(env).mdp`` is ``FiniteMDP.from_gymnasium(env)``; ``horizon`` as in :func:`mdp_from_gymnasium`.
    """
    return GymnasiumMDP(*_mdp_and_tables(env, horizon))
