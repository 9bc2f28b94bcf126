"""The reader of Gymnasium toy-text tables ``env.unwrapped.P``, apart from :mod:`clhf_exact.envs.toy_text`.

:meth:`clhf_exact.mdp.FiniteMDP.from_gymnasium` needs this reader and :mod:`clhf_exact.envs` needs
:class:`~clhf_exact.mdp.FiniteMDP`; keeping the reader here, importing nothing but :mod:`clhf_exact._validation`,
lets both import at module level without a cycle. How terminal transitions become absorbing states, and the index
mapping, are described in :mod:`clhf_exact.envs.toy_text`, which re-exports :class:`ToyTextTables` and
:func:`gymnasium_tables`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import cast

import numpy as np

from clhf_exact._validation import PROBABILITY_ATOL, are_probability_rows, as_float_array, as_index_array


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
        observations = as_index_array("observations", observations, self.n_gym_states)
        terminated = np.broadcast_to(np.asarray(terminated, dtype=bool), observations.shape)
        mapped = np.where(terminated, self.terminal_index[observations], observations)
        if np.any(mapped < 0):
            bad = int(observations[mapped < 0].reshape(-1)[0])
            raise ValueError(
                f"terminated: no transition of this environment terminates in state {bad}, got terminated=True"
            )
        return mapped


def _is_real(value) -> bool:
    """A Python or numpy real number that is not a bool (``True`` is not a probability or a reward)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _read_row(row, where: str, n_gym: int) -> list[tuple[float, int, float, bool]]:
    """The validated ``(p, next_state, reward, terminated)`` tuples of one ``P[s][a]`` (named ``where``)."""
    if not isinstance(row, (list, tuple)) or len(row) == 0:
        raise ValueError(
            f"{where}: expected a non-empty list of (probability, next_state, reward, terminated) tuples, got {row!r}"
        )
    entries = []
    for entry in row:
        if not isinstance(entry, (list, tuple)) or len(entry) != 4:
            raise ValueError(f"{where}: expected (probability, next_state, reward, terminated) tuples, got {entry!r}")
        prob, next_state, reward, terminated = entry
        if not _is_real(prob) or not 0.0 <= prob <= 1.0:  # also False for NaN
            raise ValueError(f"{where}: expected probabilities in [0, 1], got {prob!r} in {entry!r}")
        # Only true integers: a float 1.7 (or 1.0) next state is a bug in the table, not a state to round to.
        if isinstance(next_state, (bool, np.bool_)) or not isinstance(next_state, (int, np.integer)):
            raise ValueError(
                f"{where}: expected an integer next state, got {next_state!r} "
                f"({type(next_state).__name__}) in {entry!r}"
            )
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
        raise ValueError(
            f"{where}: expected probabilities summing to 1 (within {PROBABILITY_ATOL:g}), got sum "
            f"{total!r} of {[prob for prob, _, _, _ in entries]}"
        )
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
            raise ValueError(
                f"env.unwrapped.P[{s}]: expected action keys 0..A-1 with A = {n_actions} >= 1 (as "
                f"for state 0), got {list(table[s])[:5]}"
            )
    _check_space(env, unwrapped, "observation_space", n_gym, "the number of states")
    _check_space(env, unwrapped, "action_space", n_actions, "the number of actions")
    start = as_float_array("env.unwrapped.initial_state_distrib", start, (n_gym,))
    if not are_probability_rows(start):
        raise ValueError(
            f"env.unwrapped.initial_state_distrib: expected non-negative probabilities summing to 1, "
            f"got minimum {start.min()!r} and sum {math.fsum(start)!r}"
        )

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
    # A structured dtype always has names; the stubs allow None for plain ones.
    source, action, prob, target, rew, term = (records[field] for field in cast(tuple[str, ...], records.dtype.names))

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


def episode_horizon(env, horizon: int | None) -> int:
    """H for the MDP of ``env``: ``horizon`` if given, else the environment's ``spec.max_episode_steps`` (the step
    limit of its ``TimeLimit`` wrapper), else ``env.unwrapped.horizon`` if it has one; refused if none exists
    (CliffWalking). An H that is given is checked by :class:`~clhf_exact.mdp.FiniteMDP`."""
    if horizon is not None:
        return horizon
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
    return horizon
