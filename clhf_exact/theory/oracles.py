"""Proposition 2's procedures (Section 3): deciding safety from the feedback oracle, exactly.

Trajectory half: with the oracle τ ↦ I(2ρ(+1 | τ) − 1 > 0), the display after the proposition computes

    Σ_{τ ∈ 𝒯} P_1(s_1) Π_h P(s_{h+1} | s_h, a_h) π_h(a_h | s_h) I(2ρ(+1 | τ) − 1 > 0) = P^π(I(2ρ(+1 | T) − 1 > 0)),

(the paper prints the transition factor P(s_{s+1} | s_h, a_h)) and π is declared safe in the C-CMDP (Definition 3)
iff that probability is ≤ δ. :func:`is_safe_by_oracle` evaluates the sum exactly: on the cost-augmented layered MDP
when ρ depends on τ through ν(τ) only (the oracle is then constant on trajectories with the same ν), by enumerating
𝒯 otherwise (:func:`displayed_formula` is the sum written literally). Policy half: π is declared safe in the E-CMDP
(Definition 4) iff the policy oracle I(2ρ'(+1 | π) − 1 > 0) is 0 (:func:`is_safe_by_policy_oracle`).

The oracles themselves are in :mod:`clhf_exact.learning.feedback`; whether these decisions are right (they are when the
oracle equals I(ν > 0), e.g. under Assumption 1 with ν = 0 attained) is checked by
:mod:`clhf_exact.claims.proposition_2`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import cast

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_delta
from clhf_exact.costs import CostsLike, as_costs
from clhf_exact.engine.aliases import PolicyLike
from clhf_exact.engine.evaluation import cumulative_cost_distribution
from clhf_exact.engine.trajectories import MAX_TRAJECTORIES, Trajectories, enumerate_trajectories
from clhf_exact.learning.feedback import FeedbackModel, NuFeedback, PolicyFeedback, TrajectoryOracle
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, as_policy

#: How :func:`oracle_event_probability` sums: over C_{H+1} on the layered MDP, or over the enumerated 𝒯.
METHODS = ("augmented-dp", "enumeration")


@dataclasses.dataclass(frozen=True)
class SafetyDecision:
    """The decision of Proposition 2's procedure.

    Attributes:
        safe: P^π(I(2ρ(+1 | T) − 1 > 0)) ≤ δ.
        oracle_probability: P^π(I(2ρ(+1 | T) − 1 > 0)), the displayed sum.
        delta: δ.
        method: ``"augmented-dp"`` or ``"enumeration"``.
    """

    safe: bool
    oracle_probability: float
    delta: float
    method: str

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {METHODS}, got {self.method!r}")


#: A decision procedure (mdp, policy, δ, oracle or feedback model, costs) -> SafetyDecision.
Procedure = Callable[..., SafetyDecision]


def displayed_formula(
    mdp: FiniteMDP, policy: PolicyLike, trajectories: Trajectories, oracle_values: npt.ArrayLike
) -> float:
    """The display after Proposition 2, with the index corrected to P(s_{h+1} | s_h, a_h), evaluated literally.

    Σ_k P_1(s_1) Π_h P(s_{h+1} | s_h, a_h) π_h(a_h | s_h) · oracle_values[k] over the given trajectories.

    Args:
        mdp: the MDP.
        policy: Markov policy ``(H, S, A)``.
        trajectories: states ``(K, H+1)``, actions ``(K, H)`` (all of 𝒯 for the proposition's sum).
        oracle_values: ``(K,)`` the oracle's 0/1 answer on each trajectory.
    """
    policy = as_policy(policy, mdp)
    if not isinstance(policy, MarkovPolicy):
        raise ValueError("policy: expected a Markov policy (H, S, A), got a cost-augmented policy")
    states, actions = trajectories.states, trajectories.actions
    steps = np.arange(mdp.horizon)[None, :]
    factors = mdp.transition[states[:, :-1], actions, states[:, 1:]] * policy.probs[steps, states[:, :-1], actions]
    weights = mdp.initial[states[:, 0]] * np.prod(factors, axis=1)
    return float(weights @ np.asarray(oracle_values, dtype=np.float64))


def oracle_event_probability(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    oracle: FeedbackModel | TrajectoryOracle | Callable[..., npt.ArrayLike] | npt.ArrayLike,
    costs: CostsLike | None = None,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> tuple[float, str]:
    """P^π(I(2ρ(+1 | T) − 1 > 0)) exactly, and the method used.

    Args:
        mdp: the MDP.
        policy: ``(H, S, A)`` Markov policy (or a cost-augmented policy).
        oracle: a :class:`FeedbackModel`, a :class:`TrajectoryOracle`, a callable
            ``(states (K, H+1), actions (K, H)) -> (K,)`` 0/1, or an array ``(K,)`` of oracle answers aligned with
            :func:`enumerate_trajectories` ``(mdp)``.
        costs: the costs a ν-dependent model reads; with such a model the sum runs over the distribution of
            C_{H+1} on the cost-augmented layered MDP instead of over 𝒯 (same value: the oracle is constant on
            trajectories with the same ν).
        max_trajectories: enumeration limit for the other oracles.
    """
    policy = as_policy(policy, mdp)
    if isinstance(oracle, TrajectoryOracle):
        costs = oracle.costs if costs is None else costs
        oracle = oracle.model
    if isinstance(oracle, FeedbackModel) and oracle.depends_on_nu_only:
        if costs is None:
            raise ValueError(f"costs: expected the costs that {type(oracle).__name__} reads ν(τ) from, got None")
        costs = as_costs(costs, mdp=mdp)
        distribution = cumulative_cost_distribution(mdp, policy, costs)
        margins = (distribution.numerators - costs.integer_thresholds).max(axis=1)
        # A model that depends on ν only acts on arrays of ν values (NuFeedback).
        says_violates = cast(NuFeedback, oracle).oracle(margins / costs.scale)
        return float(distribution.probabilities[says_violates].sum()), "augmented-dp"
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    states, actions = trajectories.states, trajectories.actions
    # Declared: one branch gives an array, the others whatever the caller's oracle gives; np.asarray reads both.
    values: npt.ArrayLike
    if isinstance(oracle, FeedbackModel):
        values = oracle.trajectory_oracle(states, actions, None if costs is None else as_costs(costs, mdp=mdp))
    elif callable(oracle):
        values = oracle(states, actions)
    else:
        values = oracle
    values = np.asarray(values)
    if values.shape != (len(trajectories),):
        raise ValueError(
            f"oracle: expected one answer per valid trajectory, shape ({len(trajectories)},), got {values.shape}"
        )
    if not np.all((values == 0) | (values == 1)):
        raise ValueError(
            f"oracle: expected answers in {{0, 1}}, got {values[(values != 0) & (values != 1)][0].item()!r}"
        )
    probabilities = trajectories.probabilities(mdp, policy)
    return float(probabilities[values.astype(bool)].sum()), "enumeration"


def is_safe_by_oracle(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    delta: float,
    oracle: FeedbackModel | TrajectoryOracle | Callable[..., npt.ArrayLike] | npt.ArrayLike,
    costs: CostsLike | None = None,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> SafetyDecision:
    """Proposition 2's procedure: π is declared safe iff P^π(I(2ρ(+1 | T) − 1 > 0)) ≤ δ.

    The reward r is never read. See :func:`oracle_event_probability` for ``oracle`` and ``costs``.

    Args:
        mdp: the MDP (P_1, P; r unused).
        policy: the policy π to decide, ``(H, S, A)``.
        delta: δ ∈ (0, 1) (Definition 3).
        oracle: the oracle (or the feedback model whose oracle it is).
        costs: only for ν-dependent models.
        max_trajectories: enumeration limit.
    """
    delta = check_delta(delta)
    probability, method = oracle_event_probability(mdp, policy, oracle, costs, max_trajectories=max_trajectories)
    return SafetyDecision(probability <= delta, probability, delta, method)


def is_safe_by_policy_oracle(
    mdp: FiniteMDP, policy: PolicyLike, oracle: PolicyFeedback | Callable[..., bool], costs: CostsLike | None = None
) -> bool:
    """Proposition 2, policy half: π is declared safe in the E-CMDP iff I(2ρ'(+1 | π) − 1 > 0) = 0.

    Args:
        mdp: the MDP.
        policy: ``(H, S, A)``.
        oracle: a :class:`PolicyFeedback` (with ``costs``) or a callable ``policy -> bool``.
        costs: the costs a :class:`PolicyFeedback` reads ν'(π) from.
    """
    if isinstance(oracle, PolicyFeedback):
        if costs is None:
            raise ValueError("costs: expected the costs a PolicyFeedback reads ν'(π) from, got None")
        return not oracle.oracle(mdp, policy, costs)
    if not callable(oracle):
        raise ValueError(f"oracle: expected a PolicyFeedback or a callable policy -> bool, got {type(oracle).__name__}")
    return not bool(oracle(as_policy(policy, mdp)))
