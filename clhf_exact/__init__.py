"""clhf_exact: an exact analytical toolkit for constraint learning from human feedback (CLHF).

The package follows the paper's table of contents:

- Section 2 (MDPs, C-CMDP, E-CMDP): :mod:`~clhf_exact.mdp`, :mod:`~clhf_exact.costs`, :mod:`~clhf_exact.policy`,
  :mod:`~clhf_exact.trajectories`, and the cost-augmented layered MDP :mod:`~clhf_exact.augmented` on which
  :mod:`~clhf_exact.evaluation` computes everything exactly;
- Section 2.2 and Figure 1 (feedback, data collection, Assumption 1): :mod:`~clhf_exact.feedback`;
- Section 3 (Propositions 1–4, Table 1): :mod:`~clhf_exact.oracles` (Proposition 2's procedures),
  :mod:`~clhf_exact.counterexamples` (Appendix A),
  :mod:`~clhf_exact.counterexample_search` (Proposition 1 on any small MDP);
- Section 4 (decision function, losses, ERM, Theorem 1): :mod:`~clhf_exact.decision`, :mod:`~clhf_exact.losses`,
  :mod:`~clhf_exact.metrics`, :mod:`~clhf_exact.bounds`;
- Section 5 (Theorem 2; Algorithm 1 CCPG in :mod:`~clhf_exact.ccpg`; exact C-CMDP and E-CMDP optima): :mod:`~clhf_exact.gradients`, :mod:`~clhf_exact.optimal`,
  :mod:`~clhf_exact.lagrangian`, :mod:`~clhf_exact.markov_chance`;
- the paper's environments: :mod:`~clhf_exact.envs`; the paper's claims, checked: :mod:`~clhf_exact.claims`.
"""

from importlib import metadata as _metadata

from clhf_exact import envs, trajectories
from clhf_exact.augmented import LayeredMDP, build_layered_mdp, layered_mdp
from clhf_exact.ccpg import CCPGResult, ccpg, ccpg_exact
from clhf_exact.costs import Costs
from clhf_exact.evaluation import (
    CostDistribution,
    cumulative_cost_distribution,
    expected_costs,
    expected_return,
    node_distribution,
    occupancy_measure,
    return_values,
    state_distribution,
    violation_probability,
    violation_values,
)
from clhf_exact.frontier import Frontier, chance_constrained_frontier
from clhf_exact.gradients import (
    augmented_expected_return_gradient,
    augmented_violation_probability_gradient,
    augmented_violation_probability_gradient_autograd,
    expected_return_gradient,
    expected_return_gradient_autograd,
    violation_probability_gradient,
    violation_probability_gradient_autograd,
)
from clhf_exact.lattice_dual import LatticePolicy
from clhf_exact.markov_chance import MarkovChanceResult, best_markov_policy
from clhf_exact.mdp import FiniteMDP
from clhf_exact.optimal import (
    ConstrainedResult,
    min_violation_probability,
    optimal_value,
    solve_chance_constrained,
    solve_expected_constrained,
    solve_unconstrained,
)
from clhf_exact.persistence import load, save
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, softmax

try:
    # One source for the version: pyproject.toml, read from the installed distribution's metadata.
    __version__ = _metadata.version("clhf-exact")
except _metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = [
    "AugmentedPolicy",
    "CCPGResult",
    "ConstrainedResult",
    "CostDistribution",
    "Costs",
    "FiniteMDP",
    "Frontier",
    "LatticePolicy",
    "LayeredMDP",
    "MarkovChanceResult",
    "MarkovPolicy",
    "augmented_expected_return_gradient",
    "augmented_violation_probability_gradient",
    "best_markov_policy",
    "augmented_violation_probability_gradient_autograd",
    "build_layered_mdp",
    "ccpg",
    "ccpg_exact",
    "chance_constrained_frontier",
    "cumulative_cost_distribution",
    "expected_costs",
    "expected_return",
    "expected_return_gradient",
    "expected_return_gradient_autograd",
    "envs",
    "layered_mdp",
    "load",
    "min_violation_probability",
    "node_distribution",
    "occupancy_measure",
    "optimal_value",
    "return_values",
    "save",
    "SoftmaxPolicy",
    "softmax",
    "solve_chance_constrained",
    "solve_expected_constrained",
    "solve_unconstrained",
    "state_distribution",
    "trajectories",
    "violation_probability",
    "violation_probability_gradient",
    "violation_probability_gradient_autograd",
    "violation_values",
]
