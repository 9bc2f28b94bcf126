"""Hypothesis strategies for small random MDPs, costs and policies (for this package's tests and users')."""

from clhf_exact.testing.random import central_difference, random_costs, random_mdp, random_problem
from clhf_exact.testing.strategies import (
    COST_GRID,
    cost_functions,
    finite_mdps,
    logit_tables,
    markov_policies,
    problems,
)

__all__ = [
    "COST_GRID",
    "central_difference",
    "cost_functions",
    "finite_mdps",
    "logit_tables",
    "markov_policies",
    "problems",
    "random_costs",
    "random_mdp",
    "random_problem",
]
