"""Finite-horizon MDPs (Definition 1 of the paper)."""

from __future__ import annotations

import dataclasses
import hashlib
from functools import cached_property

import numpy as np

from clhf_exact._gymnasium_tables import episode_horizon, gymnasium_tables
from clhf_exact._validation import (
    as_float_array,
    check_positive_int,
    check_probability_rows,
    read_only,
    update_digest,
)


@dataclasses.dataclass(frozen=True, eq=False)
class FiniteMDP:
    """A finite MDP with horizon H (Definition 1).

    Args:
        initial: P_1, shape ``(S,)``, a probability vector.
        transition: P(s' | s, a), shape ``(S, A, S)`` indexed ``[s, a, s']``; every row sums to 1.
        reward: r(s, a, s'), shape ``(S, A, S)``. The paper bounds r in [-1, 1]; nothing here needs it.
        horizon: H >= 1, the number of actions in a trajectory (s_1, a_1, ..., s_H, a_H, s_{H+1}).

    The arrays are copied and made read-only (so are the cached :attr:`expected_reward` and :attr:`valid`), so a
    ``FiniteMDP`` never changes after construction; complex, boolean and string arrays are refused.
    Equality is identity; :attr:`fingerprint` compares contents.
    """

    initial: np.ndarray
    transition: np.ndarray
    reward: np.ndarray
    horizon: int

    def __post_init__(self) -> None:
        transition = as_float_array("transition", self.transition, (None, None, None))
        n_states, n_actions, n_next = transition.shape
        if n_next != n_states or n_states == 0 or n_actions == 0:
            raise ValueError(f"transition: expected shape (S, A, S) with S, A >= 1, got {transition.shape}")
        initial = as_float_array("initial", self.initial, (n_states,))
        reward = as_float_array("reward", self.reward, (n_states, n_actions, n_states))
        horizon = check_positive_int("horizon", self.horizon)
        check_probability_rows("initial", initial, "initial[s]")
        check_probability_rows("transition", transition, "transition[s, a, :]")
        object.__setattr__(self, "initial", initial)
        object.__setattr__(self, "transition", transition)
        object.__setattr__(self, "reward", reward)
        object.__setattr__(self, "horizon", horizon)

    @property
    def n_states(self) -> int:
        """S."""
        return self.transition.shape[0]

    @property
    def n_actions(self) -> int:
        """A."""
        return self.transition.shape[1]

    @cached_property
    def expected_reward(self) -> np.ndarray:
        """E[r(s, a, S') | s, a], shape ``(S, A)``, read-only."""
        return read_only(np.einsum("ijk,ijk->ij", self.transition, self.reward))

    @cached_property
    def valid(self) -> np.ndarray:
        """Boolean ``(S, A, S)``, read-only: the triple (s, a, s') is valid iff P(s' | s, a) > 0 (Section 2.1)."""
        return read_only(self.transition > 0)

    @cached_property
    def fingerprint(self) -> str:
        """A hash of the contents, used to cache derived structures."""
        digest = hashlib.sha1()
        for array in (self.initial, self.transition, self.reward):
            update_digest(digest, array)
        digest.update(str(self.horizon).encode())
        return digest.hexdigest()

    def with_horizon(self, horizon: int) -> FiniteMDP:
        """The same MDP with another horizon H."""
        return FiniteMDP(self.initial, self.transition, self.reward, horizon)

    @classmethod
    def from_gymnasium(cls, env: object, horizon: int | None = None) -> FiniteMDP:
        """Build the MDP from a Gymnasium toy-text environment's table ``env.unwrapped.P``.

        See :func:`clhf_exact.envs.toy_text.mdp_from_gymnasium` for how terminal transitions become
        absorbing states. Those may be appended after Gymnasium's states (Taxi: 500 → 504), so costs written in
        Gymnasium's indexing do not fit this MDP: :func:`clhf_exact.envs.gymnasium_mdp` returns the MDP with
        its index mapping, which lifts such costs and builds the common ones.
        """
        horizon = episode_horizon(env, horizon)
        tables = gymnasium_tables(env)
        return cls(tables.initial, tables.transition, tables.reward, horizon)

    def __repr__(self) -> str:
        return f"FiniteMDP(S={self.n_states}, A={self.n_actions}, H={self.horizon})"
