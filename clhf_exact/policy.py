"""Policies: tabular Markov π_h(a | s) and cost-augmented π_h(a | s, C_h), with softmax parameterisations.

A Markov policy is a table ``(H, S, A)``. A cost-augmented policy (Remark 2: "the theorem holds even if a
policy dependent on C_h is used") is a table over the nodes (h, s, C_h) of a
:class:`~clhf_exact.augmented.LayeredMDP`: one ``(n_h, A)`` array per layer h = 0..H-1. Markov policies
on that augmented state suffice for the C-CMDP optimum over all history-dependent policies.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from clhf_exact._validation import (
    are_probability_rows,
    as_float_array,
    as_index_array,
    check_mdp,
    check_positive_int,
    check_probability_rows,
)

if TYPE_CHECKING:
    from clhf_exact.augmented import LayeredMDP
    from clhf_exact.mdp import FiniteMDP


def softmax(logits: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax over ``axis``."""
    shifted = logits - np.max(logits, axis=axis, keepdims=True)
    weights = np.exp(shifted)
    return weights / weights.sum(axis=axis, keepdims=True)


@dataclasses.dataclass(frozen=True, eq=False)
class MarkovPolicy:
    """A tabular Markov policy π_h(a | s).

    Args:
        probs: shape ``(H, S, A)`` indexed ``[h, s, a]`` (h = 0..H-1 is the paper's step h+1); every row
            ``probs[h, s, :]`` is a probability vector.
    """

    probs: np.ndarray

    def __post_init__(self) -> None:
        probs = as_float_array("policy", self.probs, (None, None, None))
        if 0 in probs.shape:
            raise ValueError(f"policy: expected shape (H, S, A) with H, S, A >= 1, got {probs.shape}")
        check_probability_rows("policy", probs, "policy[h, s, :]")
        object.__setattr__(self, "probs", probs)

    @property
    def horizon(self) -> int:
        return self.probs.shape[0]

    @classmethod
    def from_logits(cls, logits: np.ndarray) -> MarkovPolicy:
        """π_h(a | s) = softmax(logits[h, s, :]); ``logits`` has shape ``(H, S, A)``."""
        logits = as_float_array("logits", logits, (None, None, None))
        return cls(softmax(logits))

    @classmethod
    def uniform(cls, mdp: FiniteMDP) -> MarkovPolicy:
        """π_h(a | s) = 1/A."""
        check_mdp(mdp)
        return cls(np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions))

    @classmethod
    def deterministic(cls, actions: np.ndarray, n_actions: int) -> MarkovPolicy:
        """The policy that plays ``actions[h, s]`` (int ``(H, S)``, each in [0, n_actions)) with probability 1."""
        n_actions = check_positive_int("n_actions", n_actions)
        actions = as_index_array("actions", actions, n_actions, ndim=2)
        return cls(np.eye(n_actions)[actions])

    def check_compatible(self, mdp: FiniteMDP) -> None:
        """Raise if the table is not ``(H, S, A)`` of ``mdp``."""
        check_mdp(mdp)
        expected = (mdp.horizon, mdp.n_states, mdp.n_actions)
        if self.probs.shape != expected:
            raise ValueError(f"policy: expected shape (H, S, A) = {expected} for this MDP, got {self.probs.shape}")

    def layer_probs(self, layered: LayeredMDP, h: int) -> np.ndarray:
        """π_h(· | s) for every node of layer h of ``layered``; shape ``(n_h, A)``."""
        return self.probs[h][layered.layers[h].states]


@dataclasses.dataclass(frozen=True, eq=False)
class AugmentedPolicy:
    """A cost-augmented policy π_h(a | s, C_h), tabular over the nodes of a :class:`LayeredMDP`.

    Args:
        layered: the cost-augmented layered MDP whose nodes index the table.
        probs: one array per layer h = 0..H-1, shape ``(n_h, A)`` indexed ``[node, a]``.

    On a layered MDP built with ``collapse=True`` the decided nodes stand for every C_h with the same
    (h, s) whose violation is already certain (or impossible); the policy acts the same on all of them.
    """

    layered: LayeredMDP
    probs: tuple

    def __post_init__(self) -> None:
        horizon = self.layered.mdp.horizon
        if len(self.probs) != horizon:
            raise ValueError(f"policy: expected {horizon} layers of probabilities (h = 0..H-1), got {len(self.probs)}")
        checked = [as_float_array(f"policy[{h}]", table, (self.layered.layers[h].size, self.layered.mdp.n_actions))
                   for h, table in enumerate(self.probs)]
        if not are_probability_rows(np.concatenate(checked)):
            # Rare path: find the first offending layer for the message.
            for h, array in enumerate(checked):
                check_probability_rows(f"policy[{h}]", array, f"policy[{h}][node, :]")
        object.__setattr__(self, "probs", tuple(checked))

    @property
    def horizon(self) -> int:
        return len(self.probs)

    @classmethod
    def from_logits(cls, layered: LayeredMDP, logits: Sequence[np.ndarray]) -> AugmentedPolicy:
        """π_h(a | node) = softmax(logits[h][node, :]) with ``logits[h]`` of shape ``(n_h, A)``."""
        return cls(layered, tuple(softmax(as_float_array(f"logits[{h}]", table, (None, None)))
                                  for h, table in enumerate(logits)))

    @classmethod
    def from_markov(cls, layered: LayeredMDP, policy: MarkovPolicy) -> AugmentedPolicy:
        """The Markov policy seen as a cost-augmented policy that ignores C_h."""
        policy.check_compatible(layered.mdp)
        return cls(layered, tuple(policy.layer_probs(layered, h) for h in range(layered.mdp.horizon)))

    @classmethod
    def from_function(
        cls, layered: LayeredMDP, function: Callable[[int, np.ndarray, np.ndarray], np.ndarray]
    ) -> AugmentedPolicy:
        """Tabulate ``function(h, states (n,), cumulative_costs (n, N) float) -> probs (n, A)`` on the nodes.

        Needs a layered MDP built with ``collapse=False``, where every node carries its exact C_h.
        """
        if layered.collapse:
            raise ValueError(
                "layered: expected a layered MDP built with collapse=False (nodes must keep C_h), got collapse=True"
            )
        tables = []
        for h in range(layered.mdp.horizon):
            layer = layered.layers[h]
            tables.append(function(h, layer.states, layer.cumulative / layered.costs.scale))
        return cls(layered, tuple(tables))

    def to_markov(self) -> MarkovPolicy:
        """π_h(a | s) ``(H, S, A)`` of a policy whose layers have one node per reachable state (all-zero costs).

        States a layer does not reach get the uniform row (they are never visited, so nothing depends on it).
        """
        mdp = self.layered.mdp
        probs = np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
        for h in range(mdp.horizon):
            states = self.layered.layers[h].states
            if len(np.unique(states)) != len(states):
                raise ValueError(f"policy: expected one node per state in layer {h} (all-zero costs), got "
                                 f"{len(states)} nodes on {len(np.unique(states))} states")
            probs[h, states] = self.probs[h]
        return MarkovPolicy(probs)

    def layer_probs(self, layered: LayeredMDP, h: int) -> np.ndarray:
        if layered is not self.layered:
            raise ValueError("policy: this cost-augmented policy belongs to another layered MDP")
        return self.probs[h]


def as_policy(policy, mdp: FiniteMDP) -> MarkovPolicy | AugmentedPolicy:
    """Accept a policy object or an ``(H, S, A)`` array of probabilities, checked against ``mdp``."""
    check_mdp(mdp)
    if isinstance(policy, AugmentedPolicy):
        if policy.layered.mdp.fingerprint != mdp.fingerprint:
            raise ValueError("policy: this cost-augmented policy was built for another MDP")
        return policy
    if not isinstance(policy, MarkovPolicy):
        policy = MarkovPolicy(policy)
    policy.check_compatible(mdp)
    return policy
