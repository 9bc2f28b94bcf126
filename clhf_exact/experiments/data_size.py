"""A data-size sweep's point: learn a constraint from clear feedback and measure it exactly (:func:`learning_point`).

A small real experiment for :func:`clhf_exact.sweeps.run_sweep` (the tests and the README's sweep example run it):
one call is one (seed, number of trajectories, loss) point, about 0.1 s, all its randomness from
``numpy.random.default_rng(seed)``, so joblib and Dask runs give identical numbers.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from clhf_exact._validation import check_positive_int

#: The learning problem of :func:`learning_point`: a random MDP (S, A, H) = (4, 2, 5) with one constraint.
LEARNING_SHAPE = (4, 2, 5)
LEARNING_METHODS = ("logistic", "squared")


def learning_point(
    seed: int, n_trajectories: int, method: str = "logistic", *, env_seed: int = 12345, bound: float = 1.0
) -> dict:
    """Learn a constraint from clear feedback and measure it exactly: one point of a data-size sweep.

    The environment is ``clhf_exact.testing.random_mdp(default_rng(env_seed), 4, 2, 5)`` with one random constraint
    (``random_costs``; about a quarter of the uniform policy's trajectories violate at the default ``env_seed``).
    ``n_trajectories`` trajectories of the uniform policy are labelled by :class:`~clhf_exact.learning.feedback.ClearFeedback`
    with ``default_rng(seed)``; the tabular decision function is fitted by convex ERM
    (:func:`~clhf_exact.learning.decision.fit_tabular_convex`, loss ``method``, ĉ ∈ [−bound, bound]); the metrics are exact
    probabilities under the uniform policy (:func:`~clhf_exact.learning.metrics.exact_metrics`). About 0.1 s.

    Returns:
        ``{"f1", "recall", "precision", "accuracy", "risk", "positive_fraction"}``: exact F1, recall, precision
        (NaN if nothing is predicted to violate) and accuracy; the empirical risk at the fit; the share of
        labels +1 in the data.
    """
    # Imported here: every worker imports this module to run any point, and cvxpy alone takes a second.
    from clhf_exact.learning.decision import TabularDecisionFunction, fit_tabular_convex
    from clhf_exact.learning.feedback import ClearFeedback, collect_iid
    from clhf_exact.learning.metrics import exact_metrics
    from clhf_exact.policy import MarkovPolicy
    from clhf_exact.testing import random_costs, random_mdp

    for argument, value in (("seed", seed), ("env_seed", env_seed)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{argument}: expected a non-negative integer, got {value!r}")
    n_trajectories = check_positive_int("n_trajectories", n_trajectories)
    if method not in LEARNING_METHODS:
        raise ValueError(f"method: expected one of {LEARNING_METHODS}, got {method!r}")
    environment_rng = np.random.default_rng(env_seed)
    mdp = random_mdp(environment_rng, *LEARNING_SHAPE)
    costs = random_costs(environment_rng, mdp, 1)
    policy = MarkovPolicy.uniform(mdp)
    data = collect_iid(mdp, policy, costs, ClearFeedback(), n_trajectories, np.random.default_rng(seed))
    fit = fit_tabular_convex(
        data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss=method, bound=bound
    )
    if fit.decision is None:
        raise RuntimeError(f"fit_tabular_convex failed: {fit.status}: {fit.message}")
    # fit_tabular_convex fits a tabular decision function.
    metrics = exact_metrics(mdp, policy, cast(TabularDecisionFunction, fit.decision), costs)
    return {
        "f1": float(metrics.f1),
        "recall": float(metrics.recall),
        "precision": float(metrics.precision),
        "accuracy": float(metrics.accuracy),
        "risk": float(fit.risk),
        "positive_fraction": float(np.mean(data.labels == 1)),
    }


__all__ = ["LEARNING_METHODS", "LEARNING_SHAPE", "learning_point"]
