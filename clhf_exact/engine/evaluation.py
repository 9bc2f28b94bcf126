"""Exact evaluation: violation probabilities, returns, expected costs, occupancy measures.

All results here are exact up to floating-point rounding of the probabilities (no sampling); the
violation event ν(T) > 0 itself is decided in exact integer arithmetic (:mod:`clhf_exact.costs`).
"""

from __future__ import annotations

import dataclasses
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Literal, cast, overload

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_choice
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import Costs, CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.aliases import PolicyLike
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.engine.lattice import ENGINES, lattice_for_engine
from clhf_exact.engine.lattice import violation_probability as lattice_violation_probability
from clhf_exact.engine.lattice_policy import LatticePolicy, policy_occupancy
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, as_policy

if TYPE_CHECKING:
    from typing_extensions import TypeIs


def state_distribution(mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None) -> np.ndarray:
    """P^π(S_h = s) for h = 1..H+1 under a Markov policy; shape ``(H+1, S)`` indexed ``[h, s]``.

    ``memory_budget`` (here and in every function of this module): bytes the computation may take, an int or a
    string like ``"2GB"`` (default :func:`clhf_exact.budget.memory_budget`); past it a ``ValueError`` says so before
    anything large is allocated.
    """
    policy = _markov(policy, mdp)
    _check_output("the state distribution (H + 1, S)", (mdp.horizon + 1) * mdp.n_states, memory_budget)
    distribution = np.empty((mdp.horizon + 1, mdp.n_states))
    distribution[0] = mdp.initial
    for h in range(mdp.horizon):
        distribution[h + 1] = np.einsum("s,sa,sat->t", distribution[h], policy.probs[h], mdp.transition)
    return distribution


def occupancy_measure(
    mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None
) -> np.ndarray | list[np.ndarray]:
    """State-action occupancy d_h(x, a) = P^π(X_h = x, A_h = a).

    Returns ``(H, S, A)`` indexed ``[h, s, a]`` for a Markov policy, and for a cost-augmented policy a list
    of ``H`` arrays ``(n_h, A)`` over the nodes x = (s, C_h) of its layered MDP.
    """
    policy = as_policy(policy, mdp)
    if _is_lattice_policy(policy):
        raise ValueError(
            "policy: the per-node occupancy of a policy on the cost lattice is not kept (it is streamed "
            "layer by layer); use expected_return / expected_costs / violation_probability"
        )
    if isinstance(policy, MarkovPolicy):
        _check_output("the occupancy measure (H, S, A)", 2 * policy.probs.size, memory_budget)
        return state_distribution(mdp, policy, memory_budget=memory_budget)[:-1, :, None] * policy.probs
    nodes = node_distribution(policy.layered, policy, memory_budget=memory_budget)
    return [nodes[h][:, None] * policy.probs[h] for h in range(mdp.horizon)]


@overload
def expected_return(
    mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None, exact: Literal[False] = False
) -> float: ...


@overload
def expected_return(
    mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None, exact: Literal[True]
) -> Fraction: ...


@overload
def expected_return(
    mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None, exact: bool = False
) -> float | Fraction: ...


def expected_return(
    mdp: FiniteMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None, exact: bool = False
) -> float | Fraction:
    """The return v^π_{r,1}(P_1) = E^π[Σ_h r(S_h, A_h, S_{h+1})] (Definition 2).

    ``exact=True`` returns a :class:`fractions.Fraction` computed in rational arithmetic
    (:mod:`clhf_exact.engine.exact_rational`; the floats of the MDP and the policy read as short rationals); the float
    result differs from it by at most :data:`FLOAT_ERROR_BOUND` · (H + 1) · H · max|r̄| (rounding of the sums).
    """
    policy = as_policy(policy, mdp)
    if _check_exact(exact):
        return _exact_outcomes(mdp, policy, None, memory_budget)[0]
    if _is_lattice_policy(policy):
        return float(np.sum(_lattice_occupancy(policy)[0] * mdp.expected_reward))
    occupancy = occupancy_measure(mdp, policy, memory_budget=memory_budget)
    if isinstance(policy, MarkovPolicy):
        return float(np.sum(occupancy * mdp.expected_reward[None]))
    return float(sum(np.sum(occupancy[h] * policy.layered.expected_reward(h)) for h in range(mdp.horizon)))


def expected_costs(
    mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike, *, memory_budget: MemoryBudget = None, exact: bool = False
) -> np.ndarray:
    """v^π_{c_n,1}(P_1) = E^π[Σ_h c_n(S_h, A_h, S_{h+1})] for each n (Definition 4); shape ``(N,)``.

    Thresholds do not enter: the E-CMDP constrains the expected sums themselves. ``exact=True``: an object array
    ``(N,)`` of :class:`fractions.Fraction` (see :func:`expected_return`; float error ≤ :data:`FLOAT_ERROR_BOUND` ·
    (H + 1) · H · max|c|).
    """
    policy = as_policy(policy, mdp)
    costs = as_costs(costs, mdp=mdp)
    if _check_exact(exact):
        return np.array(_exact_outcomes(mdp, policy, costs, memory_budget)[2], dtype=object)
    per_pair = np.einsum("sat,nsat->nsa", mdp.transition, costs.values)
    if _is_lattice_policy(policy):
        return np.einsum("sa,nsa->n", _lattice_occupancy(policy)[0], per_pair)
    occupancy = occupancy_measure(mdp, policy, memory_budget=memory_budget)
    if isinstance(policy, MarkovPolicy):
        return np.einsum("hsa,nsa->n", occupancy, per_pair)
    states = [layer.states for layer in policy.layered.layers]
    # H ≥ 1 terms: the sum is an array, never the start value 0.
    return cast(
        np.ndarray, sum(np.einsum("ia,nia->n", occupancy[h], per_pair[:, states[h]]) for h in range(mdp.horizon))
    )


def check_layered_policy(layered: LayeredMDP, policy: PolicyLike) -> MarkovPolicy | AugmentedPolicy:
    """Check that ``policy`` acts on the nodes of ``layered``: a Markov policy ``(H, S, A)`` of its MDP (or such an
    array of probabilities), or a cost-augmented policy on ``layered`` itself; errors name ``policy``."""
    if not isinstance(layered, LayeredMDP):
        raise TypeError(f"layered: expected a LayeredMDP, got {type(layered).__name__}")
    if isinstance(policy, AugmentedPolicy):
        if policy.layered is not layered:
            raise ValueError(
                "policy: expected a cost-augmented policy on this layered MDP, got one on another "
                "layered MDP (AugmentedPolicy.layered is not `layered`)"
            )
        return policy
    if not isinstance(policy, MarkovPolicy):
        if not isinstance(policy, (np.ndarray, list, tuple)):
            raise TypeError(
                f"policy: expected a MarkovPolicy, an (H, S, A) array or an AugmentedPolicy, "
                f"got {type(policy).__name__}"
            )
        # MarkovPolicy converts (and checks) an array-like of probabilities.
        policy = MarkovPolicy(cast(np.ndarray, policy))
    policy.check_compatible(layered.mdp)
    return policy


def node_distribution(
    layered: LayeredMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None
) -> list[np.ndarray]:
    """P^π(X_h = x) over the nodes x = (s, C_h) of every layer h = 0..H; a list of ``(n_h,)`` arrays.

    ``policy``: a Markov policy ``(H, S, A)`` of ``layered.mdp`` or a cost-augmented policy on ``layered``.
    """
    policy = check_layered_policy(layered, policy)
    _check_output("the node distribution", layered.n_nodes, memory_budget)
    distribution = [np.asarray(layered.initial, dtype=np.float64)]
    for h in range(layered.horizon):
        flow = (distribution[h][:, None] * policy.layer_probs(layered, h)).ravel()
        distribution.append(layered.transposed[h] @ flow)
    return distribution


def layered_outcomes(layered: LayeredMDP, policy: PolicyLike) -> tuple[float, float, np.ndarray]:
    """The return v_r^π (Definition 2), P^π(ν(T) > 0) under ``layered``'s costs and the expected costs
    v^π_{c_n,1}(P_1) ``(N,)`` (Definition 4) of ``policy``, from one forward pass over the nodes.

    The numbers of :func:`expected_return`, :func:`violation_probability` and :func:`expected_costs` at once (equal
    up to float summation order): the node masses are pushed through ``transitions[h]ᵀ`` (no transposed copies
    are built) and the occupancy is summed per (s, a) over all layers before r̄ and c̄_n are applied.
    ``policy`` as in :func:`node_distribution`.
    """
    policy = check_layered_policy(layered, policy)
    mdp = layered.mdp
    n_states, n_actions = mdp.n_states, mdp.n_actions
    occupancy = np.zeros((n_actions, n_states))
    mass = np.asarray(layered.initial, dtype=np.float64)
    for h in range(layered.horizon):
        flow = mass[:, None] * policy.layer_probs(layered, h)
        states = layered.layers[h].states
        for a in range(n_actions):
            occupancy[a] += np.bincount(states, weights=flow[:, a], minlength=n_states)
        mass = layered.transitions[h].T @ flow.ravel()
    occupancy = occupancy.T
    per_pair = np.einsum("sat,nsat->nsa", mdp.transition, layered.costs.values)
    return (
        float(np.sum(occupancy * mdp.expected_reward)),
        _probability(mass[layered.violated].sum()),
        np.einsum("sa,nsa->n", occupancy, per_pair),
    )


def _backward(
    layered: LayeredMDP, policy, rewarded: bool, terminal: np.ndarray
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Backward induction on the layered MDP: action values ``(n_h, A)`` for h < H and values ``(n_h,)`` for h ≤ H."""
    n_actions = layered.mdp.n_actions
    # Filled from the last layer back.
    values: list[Any] = [None] * (layered.horizon + 1)
    action_values: list[Any] = [None] * layered.horizon
    values[-1] = terminal.astype(np.float64)
    for h in range(layered.horizon - 1, -1, -1):
        action_values[h] = (layered.transitions[h] @ values[h + 1]).reshape(-1, n_actions)
        if rewarded:
            action_values[h] = action_values[h] + layered.expected_reward(h)
        values[h] = np.sum(policy.layer_probs(layered, h) * action_values[h], axis=1)
    return action_values, values


def violation_values(
    layered: LayeredMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Backward pass of Theorem 2 and Remark 2.

    Returns ``(P, V)``: ``P[h]`` of shape ``(n_h, A)`` is P_h^π(s, a, C_h) = P^π(ν(T) > 0 | S_h = s,
    A_h = a, C_h) for the node (s, C_h), h = 0..H-1; ``V[h]`` of shape ``(n_h,)`` is
    V_h^π(s, C_h) = Σ_a π(a | ·) P_h(s, a, C_h), h = 0..H (``V[H]`` is the violation indicator).
    ``policy`` as in :func:`node_distribution`.
    """
    policy = check_layered_policy(layered, policy)
    _check_output("the violation values P_h and V_h", (layered.mdp.n_actions + 1) * layered.n_nodes, memory_budget)
    return _backward(layered, policy, False, layered.violated)


def return_values(
    layered: LayeredMDP, policy: PolicyLike, *, memory_budget: MemoryBudget = None
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Backward induction of the return on the layered MDP: ``(Q, V)``.

    ``Q[h]`` ``(n_h, A)`` is E[Σ_{h' ≥ h} r_{h'} | node, a] (the target R_h of Algorithm 1 line 13);
    ``V[h]`` ``(n_h,)`` is Σ_a π(a | node) Q[h][node, a], h = 0..H (``V[H]`` = 0).
    ``policy`` as in :func:`node_distribution`.
    """
    policy = check_layered_policy(layered, policy)
    _check_output("the return values Q_h and V_h", (layered.mdp.n_actions + 1) * layered.n_nodes, memory_budget)
    return _backward(layered, policy, True, np.zeros(layered.layers[-1].size))


def _probability(value: float) -> float:
    """Clip a probability summed in floats to [0, 1]: rounding can put it 1e-16 outside, and δ = 1 must then still hold."""
    return float(min(1.0, max(0.0, value)))


@overload
def violation_probability(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
    exact: Literal[False] = False,
    engine: str = "auto",
) -> float: ...


@overload
def violation_probability(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
    exact: Literal[True],
    engine: str = "auto",
) -> Fraction: ...


@overload
def violation_probability(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
    exact: bool = False,
    engine: str = "auto",
) -> float | Fraction: ...


def violation_probability(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
    exact: bool = False,
    engine: str = "auto",
) -> float | Fraction:
    """P^π(ν(T) > 0), exactly, for N ≥ 1 constraints with thresholds θ_n (Equation 1, Algorithm 1 line 10).

    Args:
        mdp: the MDP.
        policy: a :class:`MarkovPolicy`, an ``(H, S, A)`` array of probabilities, or an
            :class:`AugmentedPolicy` (which may have been built for other costs: it is then evaluated on the
            joint augmented state).
        costs: :class:`Costs` or an ``(N, S, A, S)`` array; ν(τ) = 0 counts as safe.
        thresholds: θ ``(N,)``; default those of ``costs`` (zeros for an array).
        memory_budget: bytes the computation may take (int, or a string like ``"2GB"``); default
            :func:`clhf_exact.budget.memory_budget`.
        exact: return a :class:`fractions.Fraction` computed in rational arithmetic on the same layered MDP
            (:mod:`clhf_exact.engine.exact_rational`: the floats of the MDP and the policy are read as the short rationals
            the PRISM export writes, so the result equals Storm's exact-mode value). The float result is within
            :data:`FLOAT_ERROR_BOUND` · (H + 1) of it: each of the H + 1 layers sums nonnegative probabilities (total
            ≤ 1) with relative rounding error ≤ a few ulp per product and sum.
        engine: for a Markov policy, ``"auto"`` (default: the dense cost lattice,
            :mod:`clhf_exact.engine.lattice`, on a large problem whose cumulative costs fill a small integer range,
            otherwise the layered MDP), ``"lattice"`` or ``"layered"`` to choose (:data:`~clhf_exact.engine.lattice.ENGINES`;
            the same exact number either way, up to float round-off). Other policies carry their own structure and
            take ``"auto"`` only.
    """
    engine = check_choice("engine", engine, ENGINES)
    policy = as_policy(policy, mdp)
    costs = as_costs(costs, thresholds, mdp)
    if engine != "auto" and not isinstance(policy, MarkovPolicy):
        raise ValueError(
            f"engine: expected 'auto' for a {type(policy).__name__} (it is evaluated on the structure it was built "
            f"on), got {engine!r}"
        )
    if _check_exact(exact):
        return _exact_outcomes(mdp, policy, costs, memory_budget)[1]
    if _is_lattice_policy(policy):
        if policy.lattice.costs.fingerprint != costs.fingerprint:
            raise ValueError(
                "policy: a policy on the cost lattice is evaluated under the costs it was built for only; "
                "pass those costs (policy.lattice.costs)"
            )
        return _probability(_lattice_occupancy(policy)[1])
    if isinstance(policy, MarkovPolicy):
        lattice = lattice_for_engine(mdp, costs, memory_budget, engine)
        if lattice is not None:
            return _probability(lattice_violation_probability(lattice, policy.probs, memory_budget))
        layered = layered_mdp(mdp, costs, memory_budget=memory_budget)
        return _probability(node_distribution(layered, policy)[-1][layered.violated].sum())
    if policy.layered.costs.fingerprint == costs.fingerprint:
        layered = policy.layered
        return _probability(node_distribution(layered, policy, memory_budget=memory_budget)[-1][layered.violated].sum())
    return _violation_under_other_costs(mdp, policy, costs, memory_budget)


def _successors(layered: LayeredMDP, h: int) -> np.ndarray:
    """The next node of every (node, a) of layer h for each next state s', int ``(n_h · A, S)``, −1 if P(s' | s, a) = 0.

    Unique: the next node is (s', C_h + c(s, a, s')), a function of s'.
    """
    matrix = layered.transitions[h].tocoo()
    table = np.full((matrix.shape[0], layered.mdp.n_states), -1, dtype=np.int64)
    table[matrix.row, layered.layers[h + 1].states[matrix.col]] = matrix.col
    return table


def joint_outcomes(
    mdp: FiniteMDP,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike,
    first: LayeredMDP,
    second: LayeredMDP,
    *,
    memory_budget: MemoryBudget = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact joint distribution of the final nodes of two layered MDPs of ``mdp`` (two cost models) under π.

    A forward pass over the pairs (x, y) of nodes of ``first`` and ``second`` that share their state s: from (x, y),
    action a and next state s' lead to the pair of their successors with probability π(a | ·) P(s' | s, a). Both
    layered MDPs may be collapsed, so this stays small where :func:`clhf_exact.engine.evaluation.violation_probability`
    of a cost-augmented policy under other costs tracks the uncollapsed joint cumulative costs (seconds per call
    on FrozenLake with learned costs).

    Args:
        mdp: the MDP.
        policy: a Markov policy ``(H, S, A)``, or an :class:`AugmentedPolicy` on ``first``.
        first, second: layered MDPs of ``mdp``.

    Returns:
        ``(x, y, probability)``: final node indices of ``first`` and ``second`` ``(V,)`` and their probabilities.
    """
    policy = as_policy(policy, mdp)
    for name, layered in (("first", first), ("second", second)):
        if not isinstance(layered, LayeredMDP) or layered.mdp.fingerprint != mdp.fingerprint:
            raise ValueError(f"{name}: expected a LayeredMDP of this mdp")
    if isinstance(policy, AugmentedPolicy) and policy.layered is not first:
        raise ValueError("policy: expected a Markov policy or a cost-augmented policy on the layered MDP `first`")
    budget = memory_budget_bytes(memory_budget)
    n_actions = mdp.n_actions
    # Layer 0 holds one node per initial state (C_1 = 0) in both: pair them by state.
    x, y = np.argsort(first.layers[0].states), np.argsort(second.layers[0].states)
    probability = first.initial[x]
    for h in range(mdp.horizon):
        states = first.layers[h].states[x]
        acting = policy.probs[h][x] if isinstance(policy, AugmentedPolicy) else policy.probs[h][states]
        step = probability[:, None, None] * acting[:, :, None] * mdp.transition[states]  # (V, A, S)
        check_within_budget(
            f"step {h} of the joint forward pass ({len(x):,} node pairs)",
            8.0 * step.size * 6,
            budget,
            advice="use fewer or coarser cost models",
        )
        pair, action, next_state = np.nonzero(step)
        next_x = _successors(first, h)[x[pair] * n_actions + action, next_state]
        next_y = _successors(second, h)[y[pair] * n_actions + action, next_state]
        keys, inverse = np.unique(next_x * second.layers[h + 1].size + next_y, return_inverse=True)
        probability = np.bincount(inverse.ravel(), weights=step[pair, action, next_state], minlength=len(keys))
        x, y = np.divmod(keys, second.layers[h + 1].size)
    return x, y, probability


def _violation_under_other_costs(mdp: FiniteMDP, policy: AugmentedPolicy, costs: Costs, memory_budget=None) -> float:
    """A cost-augmented policy under costs other than those it conditions on, by :func:`joint_outcomes`."""
    truth = layered_mdp(mdp, costs, memory_budget=memory_budget)
    _, final, probability = joint_outcomes(mdp, policy, policy.layered, truth, memory_budget=memory_budget)
    return _probability(probability[truth.violated[final]].sum())


@dataclasses.dataclass(frozen=True)
class CostDistribution:
    """The exact distribution of the cumulative cost vector C_{H+1} = (Σ_h c_n(S_h, A_h, S_{h+1}))_n.

    Attributes:
        values: float ``(V, N)``, the distinct cost vectors of positive probability (rows sorted).
        numerators: int64 ``(V, N)``, ``values · scale`` exactly.
        scale: the common denominator D.
        probabilities: ``(V,)``.
        violates: bool ``(V,)``, max_n (C_n − θ_n) > 0 decided exactly.
    """

    values: np.ndarray
    numerators: np.ndarray
    scale: int
    probabilities: np.ndarray
    violates: np.ndarray

    def __post_init__(self) -> None:
        for name in ("values", "numerators", "probabilities", "violates"):
            array = np.array(getattr(self, name))
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    def exact_values(self) -> list[tuple[Fraction, ...]]:
        """The cost vectors as exact fractions."""
        return [tuple(Fraction(int(v), self.scale) for v in row) for row in self.numerators]

    @property
    def violation_probability(self) -> float:
        return float(self.probabilities[self.violates].sum())


def cumulative_cost_distribution(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
) -> CostDistribution:
    """The full distribution of C_{H+1} under a Markov policy (or a cost-augmented one on uncollapsed nodes)."""
    policy = as_policy(policy, mdp)
    costs = as_costs(costs, thresholds, mdp)
    if isinstance(policy, AugmentedPolicy):
        layered = policy.layered
        if layered.collapse or layered.costs.fingerprint != costs.fingerprint:
            raise ValueError(
                "policy: the cost distribution of a cost-augmented policy needs its layered MDP built with "
                "collapse=False for the same costs"
            )
    else:
        layered = layered_mdp(mdp, costs, collapse=False, memory_budget=memory_budget)
    final = node_distribution(layered, policy, memory_budget=memory_budget)[-1]
    numerators, inverse = np.unique(layered.layers[-1].cumulative, axis=0, return_inverse=True)
    probabilities = np.bincount(inverse.ravel(), weights=final, minlength=len(numerators))
    support = probabilities > 0
    numerators, probabilities = numerators[support], probabilities[support]
    violates = np.any(numerators > costs.integer_thresholds, axis=1)
    return CostDistribution(numerators / costs.scale, numerators, costs.scale, probabilities, violates)


#: Per layer, the relative rounding error of the float engine's nonnegative sums of products (a bound of a few
#: units in the last place, 2⁻⁵³ ≈ 1.1e-16 each, for the multiply and the accumulate; summation trees of scipy's
#: sparse products and numpy's pairwise sums keep the per-layer growth logarithmic in the number of terms).
FLOAT_ERROR_BOUND = 8 * 2.0**-53


def _check_exact(exact) -> bool:
    if not isinstance(exact, (bool, np.bool_)):
        raise ValueError(f"exact: expected True or False, got {exact!r}")
    return bool(exact)


def _exact_outcomes(mdp: FiniteMDP, policy, costs, memory_budget):
    from clhf_exact.engine.exact_rational import outcomes

    if _is_lattice_policy(policy):
        raise ValueError(
            "exact: a policy on the cost lattice is evaluated in floats only; exact=True takes a "
            "MarkovPolicy or an AugmentedPolicy"
        )
    if costs is None:
        costs = (
            policy.layered.costs
            if isinstance(policy, AugmentedPolicy)
            else as_costs(np.zeros((1,) + mdp.transition.shape), mdp=mdp)
        )
    if isinstance(policy, AugmentedPolicy) and policy.layered.costs.fingerprint != costs.fingerprint:
        raise ValueError("exact: a cost-augmented policy is evaluated exactly under the costs it was built for only")
    return outcomes(mdp, policy, costs, memory_budget)


def _is_lattice_policy(policy: object) -> TypeIs[LatticePolicy]:
    return bool(getattr(policy, "is_lattice_policy", False))


def _lattice_occupancy(policy) -> tuple[np.ndarray, float]:
    """The occupancy summed over layers ``(S, A)`` and P^π(ν(T) > 0) of a lattice policy (one streamed forward pass)."""
    return policy_occupancy(policy.lattice, policy)


def _check_output(what: str, n_floats: int, memory_budget) -> None:
    """Refuse an output (and its float64 temporaries, counted twice) beyond the budget; small ones pass unchecked."""
    if memory_budget is None and n_floats < 1 << 22:
        return
    check_within_budget(
        f"{what} ({int(n_floats):,} floats)",
        16.0 * n_floats,
        memory_budget_bytes(memory_budget),
        advice="shorten the horizon or coarsen the costs",
    )


def _markov(policy, mdp: FiniteMDP) -> MarkovPolicy:
    policy = as_policy(policy, mdp)
    if not isinstance(policy, MarkovPolicy):
        raise ValueError("policy: expected a Markov policy (H, S, A) here, got a cost-augmented policy")
    return policy
