"""clhf_exact: an exact analytical toolkit for constraint learning from human feedback (CLHF).

The package follows the paper's table of contents:

- Section 2 (MDPs, C-CMDP, E-CMDP): :mod:`~clhf_exact.mdp`, :mod:`~clhf_exact.costs`, :mod:`~clhf_exact.policy`,
  :mod:`~clhf_exact.engine.trajectories`, and the cost-augmented layered MDP :mod:`~clhf_exact.engine.augmented` on which
  :mod:`~clhf_exact.engine.evaluation` computes everything exactly;
- Section 2.2 and Figure 1 (feedback, data collection, Assumption 1): :mod:`~clhf_exact.learning.feedback`;
- Section 3 (Propositions 1–4, Table 1): :mod:`~clhf_exact.theory.oracles` (Proposition 2's procedures),
  :mod:`~clhf_exact.theory.counterexamples` (Appendix A),
  :mod:`~clhf_exact.theory.counterexample_search` (Proposition 1 on any small MDP);
- Section 4 (decision function, losses, ERM, Theorem 1): :mod:`~clhf_exact.learning.decision`, :mod:`~clhf_exact.learning.losses`,
  :mod:`~clhf_exact.learning.metrics`, :mod:`~clhf_exact.learning.bounds`;
- Section 5 (Theorem 2; Algorithm 1 CCPG in :mod:`~clhf_exact.learning.ccpg`; exact C-CMDP and E-CMDP optima): :mod:`~clhf_exact.engine.gradients`, :mod:`~clhf_exact.solvers.optimal`,
  :mod:`~clhf_exact.solvers.lagrangian`, :mod:`~clhf_exact.solvers.markov_chance`;
- the paper's environments: :mod:`~clhf_exact.envs`; the paper's claims, checked: :mod:`~clhf_exact.claims`.
"""

from clhf_exact import envs
from clhf_exact._version import __version__ as __version__
from clhf_exact.costs import Costs
from clhf_exact.engine import trajectories
from clhf_exact.engine.aliases import CostsLike, MemoryBudget, PolicyLike, ThresholdsLike
from clhf_exact.engine.augmented import LayeredMDP, build_layered_mdp, layered_mdp
from clhf_exact.engine.evaluation import (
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
from clhf_exact.engine.gradients import (
    augmented_expected_return_gradient,
    augmented_violation_probability_gradient,
    augmented_violation_probability_gradient_autograd,
    expected_return_gradient,
    expected_return_gradient_autograd,
    violation_probability_gradient,
    violation_probability_gradient_autograd,
)
from clhf_exact.engine.lattice_policy import LatticePolicy
from clhf_exact.io.persistence import load, save
from clhf_exact.learning.ccpg import CCPGResult, ccpg, ccpg_exact
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, softmax
from clhf_exact.solvers.frontier import Frontier, chance_constrained_frontier
from clhf_exact.solvers.markov_chance import MarkovChanceResult, best_markov_policy
from clhf_exact.solvers.optimal import (
    ConstrainedResult,
    min_violation_probability,
    optimal_value,
    solve_chance_constrained,
    solve_expected_constrained,
    solve_unconstrained,
)

__all__ = [
    "CostsLike",
    "MemoryBudget",
    "PolicyLike",
    "ThresholdsLike",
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
