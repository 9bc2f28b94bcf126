"""Brute-force enumeration of all valid trajectories: the independent reference for tiny MDPs.

A trajectory (s_1, a_1, ..., s_H, a_H, s_{H+1}) is valid if it has non-zero probability under some policy
(Section 2.1): P_1(s_1) > 0 and P(s_{h+1} | s_h, a_h) > 0 for every h. Their number grows like (A·S)^H;
past ``max_trajectories`` enumeration refuses and points to the dynamic programme on the cost-augmented
layered MDP (:func:`clhf_exact.violation_probability`), which is exact at any size.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import as_trajectory_arrays, check_mdp, read_only
from clhf_exact.costs import CostsLike, ThresholdsLike, as_costs
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, as_policy

#: Default limit on the number of trajectories :func:`enumerate_trajectories` materialises.
MAX_TRAJECTORIES = 1_000_000


def count_trajectories(mdp: FiniteMDP) -> int:
    """The exact number of valid trajectories |𝒯| (a Python int, no overflow)."""
    check_mdp(mdp)
    branching = mdp.valid.sum(axis=1)  # [s, s'] = number of actions a with P(s' | s, a) > 0
    counts = [int(v) for v in (mdp.initial > 0)]
    for _ in range(mdp.horizon):
        counts = [sum(counts[s] * int(branching[s, t]) for s in range(mdp.n_states)) for t in range(mdp.n_states)]
    return sum(counts)


@dataclasses.dataclass(frozen=True)
class Trajectories:
    """A set of K trajectories.

    Attributes:
        states: int64 ``(K, H+1)``, s_1..s_{H+1}, read-only.
        actions: int64 ``(K, H)``, a_1..a_H, read-only.

    Indices must be non-negative integers (checked against S and A where an MDP is given).
    """

    states: np.ndarray
    actions: np.ndarray

    def __post_init__(self) -> None:
        states, actions = as_trajectory_arrays(self.states, self.actions)
        object.__setattr__(self, "states", read_only(states))
        object.__setattr__(self, "actions", read_only(actions))

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def probabilities(
        self, mdp: FiniteMDP, policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike
    ) -> np.ndarray:
        """P^π(T = τ) for each trajectory, ``(K,)``: P_1(s_1) Π_h π_h(a_h | ·) P(s_{h+1} | s_h, a_h).

        A cost-augmented policy reads C_h, computed exactly along τ, from its own layered MDP's costs.
        """
        policy = as_policy(policy, mdp)
        states, actions = as_trajectory_arrays(self.states, self.actions, mdp.n_states, mdp.n_actions, mdp.horizon)
        horizon = mdp.horizon
        probability = mdp.initial[states[:, 0]].copy()
        probability *= np.prod(mdp.transition[states[:, :-1], actions, states[:, 1:]], axis=1)
        if isinstance(policy, MarkovPolicy):
            steps = np.arange(horizon)[None, :]
            return probability * np.prod(policy.probs[steps, states[:, :-1], actions], axis=1)
        own = policy.layered.costs
        per_step = own.integer_values[:, states[:, :-1], actions, states[:, 1:]]  # (N, K, H)
        prefix = np.concatenate(
            [np.zeros(per_step.shape[:2] + (1,), dtype=np.int64), np.cumsum(per_step, axis=2)], axis=2
        )
        for h in range(horizon):
            nodes = policy.layered.locate(h, states[:, h], prefix[:, :, h].T)
            probability *= policy.probs[h][nodes, actions[:, h]]
        return probability


def enumerate_trajectories(mdp: FiniteMDP, *, max_trajectories: int = MAX_TRAJECTORIES) -> Trajectories:
    """Every valid trajectory of ``mdp``, in lexicographic order of (s_1, a_1, s_2, ...).

    Raises:
        ValueError: if there are more than ``max_trajectories``; the message gives the exact count.
    """
    check_mdp(mdp)
    total = count_trajectories(mdp)
    if total > max_trajectories:
        raise ValueError(
            f"mdp: enumeration would produce {total:,} valid trajectories (S={mdp.n_states}, A={mdp.n_actions}, "
            f"H={mdp.horizon}), more than max_trajectories={max_trajectories:,}; use the exact dynamic programme "
            "on the cost-augmented layered MDP instead (clhf_exact.violation_probability, expected_return, ...)"
        )
    triple_s, triple_a, triple_next = np.nonzero(mdp.valid)
    counts = np.bincount(triple_s, minlength=mdp.n_states)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    states = np.nonzero(mdp.initial > 0)[0][:, None].astype(np.int64)
    actions = np.zeros((len(states), 0), dtype=np.int64)
    for _ in range(mdp.horizon):
        last = states[:, -1]
        per_prefix = counts[last]
        prefix = np.repeat(np.arange(len(states)), per_prefix)
        start = np.repeat(offsets[last] - np.concatenate([[0], np.cumsum(per_prefix)[:-1]]), per_prefix)
        triple = start + np.arange(len(prefix))
        states = np.column_stack([states[prefix], triple_next[triple]])
        actions = np.column_stack([actions[prefix], triple_a[triple]])
    return Trajectories(states, actions)


def violation_probability_by_enumeration(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> float:
    """Σ_τ P^π(τ) I(ν(τ) > 0) over all valid trajectories; the brute-force twin of the DP."""
    check_mdp(mdp)
    costs = as_costs(costs, thresholds, mdp)
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    probabilities = trajectories.probabilities(mdp, policy)
    return float(probabilities[costs.violates(trajectories.states, trajectories.actions)].sum())


def expected_return_by_enumeration(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> float:
    """Σ_τ P^π(τ) Σ_h r(s_h, a_h, s_{h+1}) over all valid trajectories."""
    check_mdp(mdp)
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    states, actions = trajectories.states, trajectories.actions
    returns = mdp.reward[states[:, :-1], actions, states[:, 1:]].sum(axis=1)
    # Correctly rounded: a dot product of a million terms (S = 4, A = 3, H = 5) drifts by ~1e-12.
    return math.fsum(trajectories.probabilities(mdp, policy) * returns)
