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

import numpy as np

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


def gymnasium_tables(env) -> ToyTextTables:
    """Read ``env.unwrapped.P`` and ``initial_state_distrib`` into :class:`ToyTextTables`."""
    unwrapped = getattr(env, "unwrapped", env)
    table = getattr(unwrapped, "P", None)
    start = getattr(unwrapped, "initial_state_distrib", None)
    if not isinstance(table, dict) or start is None:
        raise ValueError(
            "env: expected a Gymnasium toy-text environment with tables env.unwrapped.P and "
            f"env.unwrapped.initial_state_distrib, got {type(unwrapped).__name__}"
        )
    n_gym = len(table)
    if n_gym == 0 or sorted(table) != list(range(n_gym)):
        raise ValueError(f"env.P: expected state keys 0..S-1 with S >= 1, got {sorted(table)[:5]}...")
    n_actions = len(table[0])
    if n_actions == 0 or any(sorted(table[s]) != list(range(n_actions)) for s in table):
        raise ValueError(f"env.P: expected action keys 0..A-1 with A >= 1 for every state, got {n_actions} for state 0")
    start = np.asarray(start, dtype=np.float64)
    if start.shape != (n_gym,):
        raise ValueError(f"env.initial_state_distrib: expected shape ({n_gym},), got {start.shape}")

    # One flat record per tuple of P; the loop only reads Python objects, the rest is array work.
    records = np.array(
        [
            (s, a, float(p), int(next_state), float(r), bool(t))
            for s in range(n_gym)
            for a in range(n_actions)
            for p, next_state, r, t in table[s][a]
        ],
        dtype=[("s", np.int64), ("a", np.int64), ("p", np.float64), ("next", np.int64), ("r", np.float64), ("t", bool)],
    )
    if np.any((records["next"] < 0) | (records["next"] >= n_gym)):
        raise ValueError(
            f"env.P: expected next states in [0, {n_gym}), got {records['next'].min()}..{records['next'].max()}"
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
            ``TimeLimit`` wrapper. Environments without one (CliffWalking) need it given.
    """
    if horizon is None:
        spec = getattr(env, "spec", None)
        horizon = getattr(spec, "max_episode_steps", None)
        if horizon is None:
            name = getattr(spec, "id", type(getattr(env, "unwrapped", env)).__name__)
            raise ValueError(
                f"horizon: expected an integer H >= 1, got None and environment {name} has no "
                "spec.max_episode_steps to default to; pass horizon=H"
            )
    tables = gymnasium_tables(env)
    return FiniteMDP(tables.initial, tables.transition, tables.reward, horizon)
