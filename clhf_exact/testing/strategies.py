"""Hypothesis strategies: small random MDPs with zero transition probabilities, costs with exact ties.

Costs come from :data:`COST_GRID`, short decimals whose float sums are not exact (0.1, 0.2, 0.3), so that
trajectories whose costs sum to exactly the threshold are common and the tie rule ν = 0 ⇒ safe is exercised.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from clhf_exact.costs import Costs
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import COST_GRID


def _stochastic(draw: st.DrawFn, shape: tuple[int, ...], allow_zeros: bool = True) -> np.ndarray:
    """Rows over the last axis from small integer weights, so exact zeros occur; every row has mass."""
    low = 0 if allow_zeros else 1
    weights = draw(hnp.arrays(np.int64, shape, elements=st.integers(low, 4))).astype(np.float64)
    empty = weights.sum(axis=-1) == 0
    weights[empty, 0] = 1.0
    return weights / weights.sum(axis=-1, keepdims=True)


@st.composite
def finite_mdps(draw: st.DrawFn, max_states: int = 4, max_actions: int = 3, max_horizon: int = 5) -> FiniteMDP:
    """A FiniteMDP with 1 ≤ S ≤ max_states, 1 ≤ A ≤ max_actions, 1 ≤ H ≤ max_horizon."""
    n_states = draw(st.integers(1, max_states))
    n_actions = draw(st.integers(1, max_actions))
    horizon = draw(st.integers(1, max_horizon))
    initial = _stochastic(draw, (n_states,))
    transition = _stochastic(draw, (n_states, n_actions, n_states))
    reward = draw(hnp.arrays(np.float64, (n_states, n_actions, n_states), elements=st.sampled_from(COST_GRID)))
    return FiniteMDP(initial, transition, reward, horizon)


@st.composite
def cost_functions(draw: st.DrawFn, mdp: FiniteMDP, max_constraints: int = 3) -> Costs:
    """N ≤ max_constraints cost functions on ``mdp`` with values and thresholds from :data:`COST_GRID`."""
    n_constraints = draw(st.integers(1, max_constraints))
    shape = (n_constraints, mdp.n_states, mdp.n_actions, mdp.n_states)
    values = draw(hnp.arrays(np.float64, shape, elements=st.sampled_from(COST_GRID)))
    thresholds = draw(hnp.arrays(np.float64, (n_constraints,), elements=st.sampled_from(COST_GRID)))
    return Costs(values, thresholds)


@st.composite
def markov_policies(draw: st.DrawFn, mdp: FiniteMDP, allow_zeros: bool = True) -> MarkovPolicy:
    """A Markov policy ``(H, S, A)``, with zero probabilities unless ``allow_zeros=False``."""
    return MarkovPolicy(_stochastic(draw, (mdp.horizon, mdp.n_states, mdp.n_actions), allow_zeros))


def logit_tables(shape: tuple[int, ...]) -> st.SearchStrategy[np.ndarray]:
    """Softmax logits of the given shape, moderate so that finite differences stay accurate."""
    return hnp.arrays(np.float64, shape, elements=st.floats(-2.0, 2.0, allow_nan=False, width=64))


@st.composite
def problems(
    draw: st.DrawFn, max_states: int = 4, max_actions: int = 3, max_horizon: int = 5, max_constraints: int = 3
) -> tuple[FiniteMDP, Costs, MarkovPolicy]:
    """``(mdp, costs, policy)`` drawn together."""
    mdp = draw(finite_mdps(max_states, max_actions, max_horizon))
    return mdp, draw(cost_functions(mdp, max_constraints)), draw(markov_policies(mdp))
