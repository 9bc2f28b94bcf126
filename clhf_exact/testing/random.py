"""Seeded random small problems (numpy Generators), for checks and benchmarks outside hypothesis."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from clhf_exact.costs import Costs
from clhf_exact.mdp import FiniteMDP

#: Short decimals whose float sums are not exact (0.1 + 0.2 != 0.3), so exact ties Σ c = θ are frequent.
COST_GRID = (-1.0, -0.5, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3, 0.5, 1.0)


def random_mdp(
    rng: np.random.Generator, n_states: int, n_actions: int, horizon: int, zero_fraction: float = 0.3
) -> FiniteMDP:
    """An MDP with about ``zero_fraction`` of its transition probabilities exactly zero."""
    weights = rng.integers(1, 5, size=(n_states, n_actions, n_states)) * (
        rng.random((n_states, n_actions, n_states)) >= zero_fraction
    )
    weights[..., 0] += weights.sum(axis=-1) == 0
    initial = rng.integers(0, 3, size=n_states).astype(float)
    initial[0] += initial.sum() == 0
    reward = rng.choice(COST_GRID, size=(n_states, n_actions, n_states))
    return FiniteMDP(initial / initial.sum(), weights / weights.sum(axis=-1, keepdims=True), reward, horizon)


def random_costs(rng: np.random.Generator, mdp: FiniteMDP, n_constraints: int) -> Costs:
    """Costs and thresholds from :data:`COST_GRID`, so exact ties Σ c = θ are frequent."""
    shape = (n_constraints, mdp.n_states, mdp.n_actions, mdp.n_states)
    return Costs(rng.choice(COST_GRID, size=shape), rng.choice(COST_GRID, size=n_constraints))


def random_problem(
    rng: np.random.Generator, max_states: int = 4, max_actions: int = 3, max_horizon: int = 5, max_constraints: int = 3
) -> tuple[FiniteMDP, Costs]:
    """An MDP with S ≤ max_states, A ≤ max_actions, H ≤ max_horizon and N ≤ max_constraints costs."""
    mdp = random_mdp(
        rng,
        int(rng.integers(1, max_states + 1)),
        int(rng.integers(1, max_actions + 1)),
        int(rng.integers(1, max_horizon + 1)),
    )
    return mdp, random_costs(rng, mdp, int(rng.integers(1, max_constraints + 1)))


def central_difference(function: Callable[..., float], point: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """∂function/∂point by central differences with step ``eps``; same shape as ``point``."""
    gradient = np.zeros_like(point)
    for index in np.ndindex(point.shape):
        step = np.zeros_like(point)
        step[index] = eps
        gradient[index] = (function(point + step) - function(point - step)) / (2 * eps)
    return gradient
