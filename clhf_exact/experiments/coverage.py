"""Theorem 1 on data: the coverage experiment, both sides of the inequality on R repeated datasets.

:func:`coverage_experiment` draws R datasets (i.i.d., or sequentially collected by
:func:`~clhf_exact.learning.bounds.collect_in_rounds`), fits the exact ERM d̂ on every prefix D_K and returns the left side
R_D(d*) − R_D(d̂) + (σ/2) L_{2,K}(d̂, d*) per run and size (:class:`CoverageResult`), to compare with any bound of
:mod:`clhf_exact.learning.bounds` (e.g. :func:`~clhf_exact.learning.bounds.theorem_1_rhs`) and count failures
(:func:`~clhf_exact.learning.bounds.failure_frequency`). The Theorem 1 claim (:mod:`clhf_exact.claims.theorem_1`) runs it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import cast

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_number, check_positive_int
from clhf_exact.costs import CostsLike, as_costs
from clhf_exact.engine.trajectories import enumerate_trajectories
from clhf_exact.learning.bounds import check_sizes, collect_in_rounds
from clhf_exact.learning.decision import ConvexTabularERM, TabularDecisionFunction
from clhf_exact.learning.feedback import FeedbackDataset, FeedbackModel, collect_iid
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy


@dataclasses.dataclass(frozen=True)
class CoverageResult:
    """R datasets, each evaluated on its prefixes D_K, K ∈ sizes.

    Attributes:
        sizes: K values ``(G,)``.
        risk_gap: R_D(d*) − R_D(d̂) ``(R, G)`` (D = D_K, d̂ the exact ERM on D_K).
        l2: L_{2,K}(d̂, d*) ``(R, G)``.
        strong_convexity: σ.
        erm_status: the solver statuses seen.
    """

    sizes: np.ndarray
    risk_gap: np.ndarray
    l2: np.ndarray
    strong_convexity: float
    erm_status: tuple

    @property
    def lhs(self) -> np.ndarray:
        """R_D(d*) − R_D(d̂) + (σ/2) L_{2,K}(d̂, d*), ``(R, G)``: Theorem 1 fails at (r, K) iff this exceeds the bound."""
        return self.risk_gap + self.strong_convexity / 2 * self.l2

    def failures(self, bound: npt.ArrayLike) -> np.ndarray:
        """Bool ``(R, G)``: the inequality fails, for a bound ``(G,)`` (or a scalar)."""
        return self.lhs > np.broadcast_to(np.asarray(bound, dtype=float), self.sizes.shape)[None, :]


def coverage_experiment(
    mdp: FiniteMDP,
    costs: CostsLike,
    model: FeedbackModel,
    *,
    loss: str | LogisticLoss | SquaredLoss = "logistic",
    sizes: npt.ArrayLike = (25, 50, 100, 200),
    n_runs: int = 20,
    cost_bound: float = 1.0,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike | None = None,
    next_policy: Callable[[FeedbackDataset], MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike]
    | None = None,
    round_size: int = 1,
    seed: int = 0,
) -> CoverageResult:
    """Theorem 1's two sides on R repeated datasets, for the tabular class ℋ_b with M = 1.

    Each run draws one dataset of size max(sizes), i.i.d. from ``policy`` or sequentially from ``next_policy``
    (:func:`collect_in_rounds`), labelled by ``model``; on every prefix D_K it computes the exact ERM
    d̂ = argmin_{ℋ_b} R_{D_K} (:class:`ConvexTabularERM` over the support 𝒯, so repeated trajectories cost
    nothing), d*(τ) = argmin_{[−bH, bH]} E[ℓ(Yx) | τ] from the model's exact log-odds
    (:meth:`LogisticLoss.bayes_decision`), R_{D_K}(d*) − R_{D_K}(d̂) and L_{2,K}(d̂, d*).

    Args:
        mdp: a small MDP (𝒯 is enumerated).
        costs: the true costs (for ν(τ)).
        model: the feedback model ρ.
        loss: ``"logistic"`` or ``"squared"``.
        sizes: increasing K values ``(G,)``.
        n_runs: R.
        cost_bound: b.
        policy: Markov policy for i.i.d. data; exactly one of ``policy``, ``next_policy``.
        next_policy: ``dataset -> policy`` for sequential data.
        round_size: trajectories per generator update in sequential collection.
        seed: run r uses ``numpy.random.default_rng([seed, r])``.
    """
    sizes = check_sizes(sizes).astype(int)
    if np.any(np.diff(sizes) <= 0):
        raise ValueError(f"sizes: expected increasing K values, got {sizes.tolist()}")
    n_runs = check_positive_int("n_runs", n_runs)
    if (policy is None) == (next_policy is None):
        raise ValueError("policy, next_policy: expected exactly one of them (i.i.d. or sequential data)")
    loss = get_loss(loss)
    costs = as_costs(costs, mdp=mdp)
    interval = check_number("cost_bound", cost_bound, 0.0, low_open=True) * mdp.horizon
    support = enumerate_trajectories(mdp)
    support_rows = np.concatenate([support.states, support.actions], axis=1)
    bayes = loss.bayes_decision(model.trajectory_log_odds(support.states, support.actions, costs), interval)
    erm = ConvexTabularERM(support.states, support.actions, mdp.n_states, mdp.n_actions, loss=loss, bound=cost_bound)
    risk_gap = np.empty((n_runs, len(sizes)))
    l2 = np.empty((n_runs, len(sizes)))
    statuses = set()
    for run in range(n_runs):
        rng = np.random.default_rng([seed, run])
        if policy is not None:
            data = collect_iid(mdp, policy, costs, model, int(sizes[-1]), rng)
        else:
            assert next_policy is not None  # exactly one of policy, next_policy is given (checked above)
            data = collect_in_rounds(mdp, costs, model, int(sizes[-1]), next_policy, rng, round_size=round_size)
        index = _support_index(support_rows, np.concatenate([data.states, data.actions], axis=1))
        positive_label = data.labels == 1
        for g, size in enumerate(sizes):
            prefix, labels = index[:size], positive_label[:size]
            positive = np.bincount(prefix[labels], minlength=len(support))
            negative = np.bincount(prefix[~labels], minlength=len(support))
            result = erm.fit(positive, negative)
            statuses.add(result.status)
            if result.decision is None:
                raise RuntimeError(f"ERM failed on run {run}, K = {size}: {result.message}")
            # ConvexTabularERM fits a tabular decision function.
            d_hat = cast(TabularDecisionFunction, result.decision)(support.states, support.actions)
            signs = np.where(labels, 1.0, -1.0)
            risk_star = np.mean(loss(signs * bayes[prefix]))
            risk_hat = np.mean(loss(signs * d_hat[prefix]))
            risk_gap[run, g] = risk_star - risk_hat
            l2[run, g] = np.mean((d_hat[prefix] - bayes[prefix]) ** 2)
    return CoverageResult(sizes, risk_gap, l2, loss.strong_convexity(interval), tuple(sorted(statuses)))


def _support_index(support_rows: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Position in ``support_rows`` (J, W) (distinct rows) of each of ``rows`` (K, W), all of which occur in it."""
    unique, inverse = np.unique(np.concatenate([support_rows, rows]), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    if len(unique) != len(support_rows):
        raise ValueError("rows: expected every trajectory to be a valid trajectory of the MDP")
    position = np.empty(len(unique), dtype=np.int64)
    position[inverse[: len(support_rows)]] = np.arange(len(support_rows))
    return position[inverse[len(support_rows) :]]


__all__ = ["CoverageResult", "coverage_experiment"]
