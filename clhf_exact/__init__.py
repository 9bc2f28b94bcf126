"""clhf_exact: an exact analytical toolkit for constraint learning from human feedback (CLHF).

The package follows the paper's table of contents:

- Section 2 (MDPs, C-CMDP, E-CMDP): :mod:`~clhf_exact.mdp`, :mod:`~clhf_exact.costs`, :mod:`~clhf_exact.policy`,
  :mod:`~clhf_exact.trajectories`, and the cost-augmented layered MDP :mod:`~clhf_exact.augmented` on which
  :mod:`~clhf_exact.evaluation` computes everything exactly;
- Section 5 (Theorem 2): :mod:`~clhf_exact.gradients`;
- the paper's environments: :mod:`~clhf_exact.envs`; the paper's claims, checked: :mod:`~clhf_exact.claims`.
"""

from clhf_exact.augmented import LayeredMDP, build_layered_mdp, layered_mdp
from clhf_exact.costs import Costs
from clhf_exact.evaluation import (
    CostDistribution,
    cumulative_cost_distribution,
    expected_costs,
    expected_return,
    node_distribution,
    occupancy_measure,
    state_distribution,
    violation_probability,
    violation_values,
)
from clhf_exact.gradients import (
    augmented_violation_probability_gradient,
    augmented_violation_probability_gradient_autograd,
    expected_return_gradient,
    expected_return_gradient_autograd,
    violation_probability_gradient,
    violation_probability_gradient_autograd,
)
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, softmax

__version__ = "0.1.0"

__all__ = [
    "AugmentedPolicy",
    "CostDistribution",
    "Costs",
    "FiniteMDP",
    "LayeredMDP",
    "MarkovPolicy",
    "augmented_violation_probability_gradient",
    "augmented_violation_probability_gradient_autograd",
    "build_layered_mdp",
    "cumulative_cost_distribution",
    "expected_costs",
    "expected_return",
    "expected_return_gradient",
    "expected_return_gradient_autograd",
    "layered_mdp",
    "node_distribution",
    "occupancy_measure",
    "softmax",
    "state_distribution",
    "violation_probability",
    "violation_probability_gradient",
    "violation_probability_gradient_autograd",
    "violation_values",
]
