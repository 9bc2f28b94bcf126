"""Seeded random small problems, and hypothesis strategies for small random MDPs, costs and policies.

:mod:`clhf_exact.testing.random` needs only numpy; the strategies of :mod:`clhf_exact.testing.strategies` need
``hypothesis`` (the ``testing`` extra) and are imported from here only when one of them is asked for.
"""

from clhf_exact.testing.random import COST_GRID, central_difference, random_costs, random_mdp, random_problem

_STRATEGIES = ("cost_functions", "finite_mdps", "logit_tables", "markov_policies", "problems")

__all__ = [
    "COST_GRID",
    "central_difference",
    "random_costs",
    "random_mdp",
    "random_problem",
    *_STRATEGIES,
]


def __getattr__(name: str):
    if name in _STRATEGIES:
        from clhf_exact.testing import strategies

        return getattr(strategies, name)
    raise AttributeError(f"module 'clhf_exact.testing' has no attribute {name!r}")
