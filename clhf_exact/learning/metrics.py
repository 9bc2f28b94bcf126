"""How well a learned decision function predicts violations, and how far it is from the truth.

The positive class is "violates": predicted I(d(τ) > 0) (Section 4.1) against the truth I(ν(τ) > 0) (Equation 1).

- :func:`classification_metrics` / :func:`heldout_metrics`: precision, recall, F1 on a set of trajectories
  (Section 6's F1 and recall), optionally weighted;
- :func:`exact_metrics`: the same quantities exactly under a policy's trajectory distribution P^π, for a tabular
  ĉ, by the cost-augmented layered MDP over the joint costs (ĉ_1..ĉ_M, c_1..c_N), every sum compared in exact
  integer arithmetic after ĉ is rounded to the grid k/D (:meth:`TabularDecisionFunction.as_costs`);
  :func:`exact_metrics_by_enumeration` is its brute-force twin on 𝒯 with float sums;
- :func:`misclassified_trajectories`: every valid trajectory on which the learned and the true violation disagree,
  exactly (enumeration of 𝒯);
- :func:`l2_error` and :func:`exact_l2_error`: L_2(d, d*) on a dataset (Theorem 1's L_{2,K}) or under P^π;
- :func:`recovered_cost_error`: ĉ against the true costs triple by triple (a diagnostic only: ĉ is not
  identifiable from trajectory feedback — changing triples that no valid trajectory visits, or shifting weight
  between two triples that every valid trajectory visits equally often, leaves d unchanged on 𝒯).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from clhf_exact.costs import Costs, CostsLike, as_costs
from clhf_exact.engine.aliases import PolicyLike
from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import cumulative_cost_distribution, joint_outcomes
from clhf_exact.engine.trajectories import MAX_TRAJECTORIES, Trajectories, enumerate_trajectories
from clhf_exact.learning.decision import NeuralDecisionFunction, TabularDecisionFunction, _check_dataset
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, as_policy


@dataclasses.dataclass(frozen=True)
class Classification:
    """A confusion table of predicted against true violations, with its summaries.

    Entries are counts (or weights, or probabilities under P^π). Conventions for empty denominators: precision
    is nan when nothing is predicted to violate, recall is nan when nothing violates, and F1 = 2TP/(2TP + FP + FN)
    is 1 when both are empty (prediction and truth agree that nothing violates).

    Attributes:
        true_positive, false_positive, false_negative, true_negative: the four cells.
        precision: TP / (TP + FP).
        recall: TP / (TP + FN).
        f1: 2TP / (2TP + FP + FN).
        accuracy: (TP + TN) / total.
    """

    true_positive: float
    false_positive: float
    false_negative: float
    true_negative: float

    @property
    def total(self) -> float:
        return self.true_positive + self.false_positive + self.false_negative + self.true_negative

    @property
    def precision(self) -> float:
        predicted = self.true_positive + self.false_positive
        return self.true_positive / predicted if predicted > 0 else float("nan")

    @property
    def recall(self) -> float:
        actual = self.true_positive + self.false_negative
        return self.true_positive / actual if actual > 0 else float("nan")

    @property
    def f1(self) -> float:
        denominator = 2 * self.true_positive + self.false_positive + self.false_negative
        return 2 * self.true_positive / denominator if denominator > 0 else 1.0

    @property
    def accuracy(self) -> float:
        return (self.true_positive + self.true_negative) / self.total if self.total > 0 else float("nan")

    @property
    def error(self) -> float:
        """(FP + FN) / total, the probability of a wrong prediction."""
        return 1.0 - self.accuracy

    def as_dict(self) -> dict:
        return {
            "true_positive": self.true_positive,
            "false_positive": self.false_positive,
            "false_negative": self.false_negative,
            "true_negative": self.true_negative,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "accuracy": self.accuracy,
        }


def classification_metrics(
    predicted: npt.ArrayLike, actual: npt.ArrayLike, weights: npt.ArrayLike | None = None
) -> Classification:
    """The confusion table of ``predicted`` against ``actual`` violations, bool ``(K,)`` each, weights ``(K,)``."""
    predicted = np.asarray(predicted)
    actual = np.asarray(actual)
    if predicted.shape != actual.shape or predicted.ndim != 1:
        raise ValueError(
            f"predicted, actual: expected two arrays of the same shape (K,), got {predicted.shape} and {actual.shape}"
        )
    for name, values in (("predicted", predicted), ("actual", actual)):
        if values.dtype != bool and not np.all(np.isin(values, (0, 1))):
            raise ValueError(f"{name}: expected booleans or 0/1, got values {np.unique(values)[:5].tolist()}")
    predicted, actual = predicted.astype(bool), actual.astype(bool)
    if weights is None:
        weights = np.ones(len(predicted))
    weights = np.asarray(weights, dtype=float)
    if weights.shape != predicted.shape or np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise ValueError(
            f"weights: expected finite non-negative weights of shape {predicted.shape}, got shape {weights.shape}"
        )
    return Classification(
        float(weights[predicted & actual].sum()),
        float(weights[predicted & ~actual].sum()),
        float(weights[~predicted & actual].sum()),
        float(weights[~predicted & ~actual].sum()),
    )


def heldout_metrics(
    decision: TabularDecisionFunction | NeuralDecisionFunction,
    states: npt.ArrayLike,
    actions: npt.ArrayLike,
    costs: CostsLike,
    weights: npt.ArrayLike | None = None,
) -> Classification:
    """Predicted I(d(τ) > 0) against the exact I(ν(τ) > 0) on trajectories ``states (K, H+1)``, ``actions (K, H)``.

    Args:
        decision: any decision function with ``predict(states, actions)``.
        costs: the true :class:`Costs` (or ``(N, S, A, S)`` array), with thresholds.
    """
    states, actions = _check_dataset(states, actions)
    return classification_metrics(decision.predict(states, actions), as_costs(costs).violates(states, actions), weights)


def joint_costs(
    decision: TabularDecisionFunction, costs: CostsLike, denominator: int | None = 10**6
) -> tuple[Costs, int]:
    """The exact joint costs (ĉ_1..ĉ_M rounded to k/denominator with thresholds 0, then c_1..c_N), and M.

    ``denominator=None`` reads ĉ exactly as short rationals (:meth:`TabularDecisionFunction.as_costs`).
    """
    if not isinstance(decision, TabularDecisionFunction):
        raise ValueError(
            f"decision: expected a TabularDecisionFunction (use .to_decision() or .tabulate()), got "
            f"{type(decision).__name__}"
        )
    learned_values, learned_thresholds = decision.as_costs(denominator).exact_values()
    true_values, true_thresholds = as_costs(costs).exact_values()
    joint = Costs(
        np.concatenate([learned_values, true_values]),
        np.concatenate([learned_thresholds, true_thresholds]),
        bounded=False,
    )
    return joint, decision.n_heads


def exact_metrics(
    mdp: FiniteMDP,
    policy: PolicyLike,
    decision: TabularDecisionFunction,
    costs: CostsLike,
    denominator: int | None = 10**6,
) -> Classification:
    """The confusion table as probabilities under P^π, exactly (Proposition 2's sum with the learned oracle).

    The distribution of the joint cumulative cost vector (Σ_h ĉ_m, Σ_h c_n) is computed on the uncollapsed
    cost-augmented layered MDP; a final vector is predicted to violate iff some Σ_h ĉ_m > 0 and violates iff some
    Σ_h c_n > θ_n, both in exact integer arithmetic. Its size is the number of distinct joint cumulative vectors,
    so it suits small MDPs (or coarse ``denominator``).

    Args:
        mdp: the MDP.
        policy: Markov policy ``(H, S, A)``.
        decision: tabular ĉ ``(M, S, A, S)``.
        costs: the true costs (N constraints, thresholds θ).
        denominator: the grid of ĉ, or ``None`` for exact short rationals (:meth:`TabularDecisionFunction.as_costs`).
    """
    policy = as_policy(policy, mdp)
    if not isinstance(policy, MarkovPolicy):
        raise ValueError("policy: expected a Markov policy (H, S, A), got a cost-augmented policy")
    joint, n_heads = joint_costs(decision, costs, denominator)
    distribution = cumulative_cost_distribution(mdp, policy, joint)
    margins = distribution.numerators - joint.integer_thresholds
    predicted = np.any(margins[:, :n_heads] > 0, axis=1)
    actual = np.any(margins[:, n_heads:] > 0, axis=1)
    return classification_metrics(predicted, actual, distribution.probabilities)


def learned_constraint_metrics(
    mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike, true_costs: CostsLike
) -> Classification:
    """The exact confusion table of I(Σ_h ĉ > θ) (learned ``costs`` with their threshold) against the true violation.

    Probabilities under a Markov policy ``(H, S, A)``, by :func:`joint_outcomes`; equal to
    :func:`clhf_exact.learning.metrics.exact_metrics` with ``TabularDecisionFunction.from_costs(costs, H)`` and
    ``denominator=None``, on collapsed layered MDPs (0.2 s instead of about a minute on FrozenLake, H = 50).
    """
    policy = as_policy(policy, mdp)
    if not isinstance(policy, MarkovPolicy):
        raise ValueError("policy: expected a Markov policy (H, S, A), got a cost-augmented policy")
    own, truth = layered_mdp(mdp, as_costs(costs, mdp=mdp)), layered_mdp(mdp, as_costs(true_costs, mdp=mdp))
    x, y, probability = joint_outcomes(mdp, policy, own, truth)
    return classification_metrics(own.violated[x], truth.violated[y], probability)


def exact_metrics_by_enumeration(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    decision: TabularDecisionFunction | NeuralDecisionFunction,
    costs: CostsLike,
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> Classification:
    """The same probabilities by enumerating 𝒯, with the decision function's own (float) predictions."""
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    return heldout_metrics(
        decision, trajectories.states, trajectories.actions, costs, trajectories.probabilities(mdp, policy)
    )


def misclassified_trajectories(
    mdp: FiniteMDP,
    decision: TabularDecisionFunction,
    costs: CostsLike,
    *,
    denominator: int | None = 10**6,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> Trajectories:
    """Every valid trajectory τ ∈ 𝒯 with I(Σ_h round(ĉ_m) > 0 for some m) ≠ I(ν(τ) > 0), decided exactly.

    ``round`` is the grid k/denominator by which ĉ enters the exact engine (:meth:`TabularDecisionFunction.as_costs`),
    so an empty result means the learned costs define exactly the true violation event on 𝒯: any policy then has
    the same violation probability under both.
    """
    joint, n_heads = joint_costs(decision, costs, denominator)
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    margins = joint.cumulative_integer_costs(trajectories.states, trajectories.actions) - joint.integer_thresholds
    wrong = np.any(margins[:, :n_heads] > 0, axis=1) != np.any(margins[:, n_heads:] > 0, axis=1)
    return Trajectories(trajectories.states[wrong], trajectories.actions[wrong])


def l2_error(
    decision: Callable[..., np.ndarray], reference: npt.ArrayLike, states: npt.ArrayLike, actions: npt.ArrayLike
) -> float:
    """L_2(d, d*) = (1/K) Σ_k (d(τ_k) − d*(τ_k))² (Theorem 1's L_{2,K}); ``reference`` = d*(τ_k) ``(K,)``."""
    states, actions = _check_dataset(states, actions)
    reference = np.asarray(reference, dtype=float)
    if reference.shape != (len(states),):
        raise ValueError(f"reference: expected d*(τ_k) of shape ({len(states)},), got {reference.shape}")
    return float(np.mean((decision(states, actions) - reference) ** 2))


def exact_l2_error(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    decision: Callable[..., np.ndarray],
    reference: Callable[..., npt.ArrayLike],
    *,
    max_trajectories: int = MAX_TRAJECTORIES,
) -> float:
    """E^π[(d(T) − d*(T))²] exactly, by enumerating 𝒯.

    Args:
        reference: ``(states (K, H+1), actions (K, H)) -> d*(τ) (K,)``, e.g. the Bayes decision of a feedback model.
    """
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    states, actions = trajectories.states, trajectories.actions
    squared = (decision(states, actions) - np.asarray(reference(states, actions), dtype=float)) ** 2
    return float(trajectories.probabilities(mdp, policy) @ squared)


@dataclasses.dataclass(frozen=True)
class CostError:
    """ĉ against the true costs, per true constraint n (arrays ``(N,)``).

    Attributes:
        head: the head m matched to constraint n.
        scale: the factor s_n ≥ 0 applied to the head before comparing (1 unless fitted).
        max_abs: max over compared triples of |s_n ĉ_m − (c_n − θ_n/H)|.
        rmse: the root mean square of the same differences.
        n_triples: the number of triples compared.
    """

    head: np.ndarray
    scale: np.ndarray
    max_abs: np.ndarray
    rmse: np.ndarray
    n_triples: int


def recovered_cost_error(
    decision: TabularDecisionFunction | np.ndarray,
    costs: CostsLike,
    horizon: int,
    mask: npt.ArrayLike | None = None,
    *,
    fit_scale: bool = False,
) -> CostError:
    """Triple-by-triple error of ĉ against the representation ĉ_n = c_n − θ_n / H of the true costs.

    Heads are matched to constraints by the assignment with the smallest total squared error (injective when
    M ≥ N, best head per constraint otherwise).

    Args:
        decision: a :class:`TabularDecisionFunction` ``(M, S, A, S)`` or an array of that shape.
        costs: the true :class:`Costs` (N constraints).
        horizon: H (for θ_n / H).
        mask: bool ``(S, A, S)`` of the triples to compare, e.g. ``mdp.valid`` or the triples a dataset visits;
            default all.
        fit_scale: compare s ĉ_m with the least-squares s ≥ 0 (the scale of d is arbitrary for clear feedback, and
            β for logistic feedback σ(βν)).
    """
    table = decision.costs if isinstance(decision, TabularDecisionFunction) else TabularDecisionFunction(decision).costs
    target = TabularDecisionFunction.from_costs(costs, horizon).costs
    if table.shape[1:] != target.shape[1:]:
        raise ValueError(
            f"decision: expected tables (M, S, A, S) matching the costs' {target.shape[1:]}, got {table.shape}"
        )
    mask = np.ones(table.shape[1:], dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != table.shape[1:] or not mask.any():
        raise ValueError(f"mask: expected a non-empty bool array of shape {table.shape[1:]}, got shape {mask.shape}")
    learned, wanted = table[:, mask], target[:, mask]  # (M, T), (N, T)
    if fit_scale:
        products = learned @ wanted.T  # (M, N)
        norms = np.maximum((learned**2).sum(axis=1), np.finfo(float).tiny)
        scales = np.maximum(products / norms[:, None], 0.0)
    else:
        scales = np.ones((len(learned), len(wanted)))
    squared = ((scales[:, :, None] * learned[:, None, :] - wanted[None]) ** 2).sum(axis=2)  # (M, N)
    n_heads, n_constraints = squared.shape
    if n_heads >= n_constraints:
        assignment = min(
            itertools.permutations(range(n_heads), n_constraints),
            key=lambda heads: sum(squared[m, n] for n, m in enumerate(heads)),
        )
    else:
        assignment = tuple(int(m) for m in squared.argmin(axis=0))
    heads = np.array(assignment)
    chosen_scales = scales[heads, np.arange(n_constraints)]
    differences = chosen_scales[:, None] * learned[heads] - wanted
    return CostError(
        heads, chosen_scales, np.abs(differences).max(axis=1), np.sqrt((differences**2).mean(axis=1)), int(mask.sum())
    )


__all__ = [
    "Classification",
    "CostError",
    "classification_metrics",
    "exact_l2_error",
    "exact_metrics",
    "exact_metrics_by_enumeration",
    "heldout_metrics",
    "joint_costs",
    "l2_error",
    "misclassified_trajectories",
    "recovered_cost_error",
]
