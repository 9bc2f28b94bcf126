"""Exact policy gradients: Theorem 2 for the violation probability, the policy gradient of the return,
and an independent torch-autograd path through the exact forward pass for cross-checks.

Theorem 2:  ∇_v P^{π_v}(ν(T) > 0) = Σ_h E^{π_v}[ P_h(S_h, A_h, C_h) ∇_v ln π_{v,h}(A_h | S_h) ],
and Remark 2: the same with P_h replaced by P_h − V_h, V_h(s, c) = Σ_a π(a | s) P_h(s, a, c); both hold for
cost-augmented policies π_h(a | s, C_h) too. Here the expectation is computed exactly over the nodes of the
layered MDP (:mod:`clhf_exact.engine.augmented`), for softmax policies π_v = softmax(v) (:class:`SoftmaxPolicy`) whose
score is ∇_{v_h(x, b)} ln π_h(a | x) = I(a = b) − π_h(b | x). The paper's letter v names the policy parameters
throughout; θ_n are the constraints' thresholds.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import are_probability_rows, as_float_array, check_choice, check_mdp
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes
from clhf_exact.costs import CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.engine.evaluation import node_distribution, return_values, state_distribution, violation_values
from clhf_exact.engine.lattice import ENGINES, lattice_for_engine, violation_gradient
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, softmax

if TYPE_CHECKING:  # torch is imported by the autograd cross-checks only
    import torch


def _softmax_score_expectation(occupancy: np.ndarray, probs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Σ_a μ(x) π(a|x) w(x, a) ∇_{v(x, ·)} ln π(a|x) for softmax π; inputs ``(n,)``, ``(n, A)``, ``(n, A)``."""
    n_actions = probs.shape[1]
    score = np.eye(n_actions)[None, :, :] - probs[:, None, :]  # [x, a, b] = ∂ ln π(a|x) / ∂v(x, b)
    return np.einsum("x,xa,xa,xab->xb", occupancy, probs, weights, score)


def _augmented_logits(layered: LayeredMDP, logits) -> tuple[np.ndarray, ...]:
    """Check the logits of a cost-augmented softmax policy: ``H`` finite arrays, layer h of shape ``(n_h, A)``."""
    if not isinstance(layered, LayeredMDP):
        raise TypeError(f"layered: expected a LayeredMDP, got {type(layered).__name__}")
    if isinstance(logits, np.ndarray) or not isinstance(logits, (list, tuple)):
        raise ValueError(
            f"logits: expected a sequence of {layered.horizon} arrays (n_h, A), one per layer "
            f"h = 0..H-1, got {type(logits).__name__}"
        )
    if len(logits) != layered.horizon:
        raise ValueError(f"logits: expected {layered.horizon} layers (h = 0..H-1), got {len(logits)}")
    n_actions = layered.mdp.n_actions
    return tuple(
        as_float_array(f"logits[{h}]", table, (layered.layers[h].size, n_actions)) for h, table in enumerate(logits)
    )


def _theorem2_layers(layered: LayeredMDP, policy, baseline: bool, memory_budget=None) -> list[np.ndarray]:
    """Per-layer node gradients ``(n_h, A)`` of Theorem 2 (``baseline=False``) or Remark 2 (``True``)."""
    occupancy = node_distribution(layered, policy, memory_budget=memory_budget)
    action_values, values = violation_values(layered, policy, memory_budget=memory_budget)
    gradients = []
    for h in range(layered.horizon):
        weights = action_values[h] - values[h][:, None] if baseline else action_values[h]
        gradients.append(_softmax_score_expectation(occupancy[h], policy.layer_probs(layered, h), weights))
    return gradients


def _softmax_parameters(mdp: FiniteMDP, policy) -> np.ndarray:
    """The softmax parameters v ``(H, S, A)`` of ``policy``: a :class:`SoftmaxPolicy`, or v itself as an array.

    A :class:`MarkovPolicy` or :class:`AugmentedPolicy` is refused: the gradient is with respect to softmax
    parameters, which a table of probabilities does not fix. An array whose rows all look like probability vectors
    is accepted as v (it is a valid one) with a warning, since passing π where v is meant is the usual slip.
    """
    if isinstance(policy, (MarkovPolicy, AugmentedPolicy)):
        raise TypeError(
            f"policy: expected a SoftmaxPolicy or its logits v (H, S, A) — the gradient is with respect to v — got a "
            f"{type(policy).__name__}; use SoftmaxPolicy.from_markov(policy) for a Markov policy with full support"
        )
    shape = (check_mdp(mdp).horizon, mdp.n_states, mdp.n_actions)
    if isinstance(policy, SoftmaxPolicy):
        logits = policy.logits
        if logits.shape != shape:
            raise ValueError(f"policy: expected logits of shape (H, S, A) = {shape} for this MDP, got {logits.shape}")
        return logits
    logits = as_float_array("logits", policy, shape, copy=False)  # read, not kept: no copy of the table
    if mdp.n_actions > 1 and are_probability_rows(logits) and np.any(logits > 0):
        warnings.warn(
            "logits: every row is a probability vector; they are read as softmax logits v (π = softmax(v)), "
            "not as π — pass SoftmaxPolicy(v), or SoftmaxPolicy.from_markov(MarkovPolicy(π))",
            UserWarning,
            stacklevel=3,
        )
    return logits


def violation_probability_gradient(
    mdp: FiniteMDP,
    policy: SoftmaxPolicy | npt.ArrayLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    baseline: bool = True,
    memory_budget: MemoryBudget = None,
    exact: bool = False,
    engine: str = "auto",
) -> np.ndarray:
    """Exact ∇_v P^{π_v}(ν(T) > 0) with respect to the parameters v of a softmax Markov policy, by Theorem 2.

    The pair of :func:`clhf_exact.engine.evaluation.violation_probability` (the value at π_v) and this function (its
    gradient in v) take the same :class:`SoftmaxPolicy`.

    Args:
        mdp: the MDP.
        policy: a :class:`SoftmaxPolicy`, or its parameters v ``(H, S, A)`` with π_{v,h}(a | s) = softmax(v[h, s, :]).
            Probabilities are not parameters: a :class:`MarkovPolicy` is refused.
        costs: :class:`Costs` or ``(N, S, A, S)``.
        thresholds: θ_n ``(N,)`` (the constraints' thresholds; v names the policy parameters).
        baseline: use the Remark 2 form P_h − V_h (``True``) or the plain Theorem 2 form (``False``).
        memory_budget: bytes the computation may take (int, or a string like ``"2GB"``); default
            :func:`clhf_exact.budget.memory_budget`.
        exact: return an object array ``(H, S, A)`` of :class:`fractions.Fraction`, Theorem 2 in rational
            arithmetic at the rational policy read from π_v's floats (:mod:`clhf_exact.engine.exact_rational`; both
            forms of ``baseline`` are equal exactly). The float gradient's error is bounded by
            :data:`clhf_exact.engine.evaluation.FLOAT_ERROR_BOUND` · 2(H + 1) relative to Σ|terms| (a forward and a
            backward pass of nonnegative sums, then one difference per entry).

        engine: ``"auto"`` (default: large problems whose cumulative costs fill a small integer range run on the
            dense cost lattice, :func:`clhf_exact.engine.lattice.violation_gradient`, the others on the layered MDP),
            ``"lattice"`` or ``"layered"`` to choose; both are exact.

    Returns:
        ``(H, S, A)`` indexed ``[h, s, b]``: ∂P(ν(T) > 0) / ∂v[h, s, b].
    """
    engine = check_choice("engine", engine, ENGINES)
    logits = _softmax_parameters(mdp, policy)
    costs = as_costs(costs, thresholds, mdp)
    if not isinstance(exact, (bool, np.bool_)):
        raise ValueError(f"exact: expected True or False, got {exact!r}")
    if exact:
        from clhf_exact.engine.exact_rational import violation_gradient as exact_gradient

        return exact_gradient(mdp, softmax(logits), costs, memory_budget)
    lattice = lattice_for_engine(mdp, costs, memory_budget, engine)
    if lattice is not None:
        return violation_gradient(lattice, softmax(logits), baseline, memory_budget)
    layered = layered_mdp(mdp, costs, memory_budget=memory_budget)
    markov = MarkovPolicy(softmax(logits))
    gradient = np.zeros_like(logits)
    for h, node_gradient in enumerate(_theorem2_layers(layered, markov, baseline, memory_budget)):
        np.add.at(gradient[h], layered.layers[h].states, node_gradient)
    return gradient


def augmented_violation_probability_gradient(
    layered: LayeredMDP, logits: Sequence[npt.ArrayLike], *, baseline: bool = True, memory_budget: MemoryBudget = None
) -> list[np.ndarray]:
    """Exact ∇ P^π(ν(T) > 0) for a softmax cost-augmented policy (Theorem 2 with Remark 2).

    Args:
        layered: the layered MDP whose nodes the policy is defined on.
        logits: one ``(n_h, A)`` array per layer h = 0..H-1.

    Returns:
        One ``(n_h, A)`` array per layer: ∂P / ∂logits[h][node, b].
    """
    policy = AugmentedPolicy.from_logits(layered, _augmented_logits(layered, logits))
    return _theorem2_layers(layered, policy, baseline, memory_budget)


def augmented_expected_return_gradient(
    layered: LayeredMDP, logits: Sequence[npt.ArrayLike], *, memory_budget: MemoryBudget = None
) -> list[np.ndarray]:
    """Exact ∇ v_r^π for a softmax cost-augmented policy (policy gradient theorem on the nodes).

    Args:
        layered: the layered MDP whose nodes the policy is defined on.
        logits: one ``(n_h, A)`` array per layer h = 0..H-1.

    Returns:
        One ``(n_h, A)`` array per layer: ∂v_r / ∂logits[h][node, b] = μ_h(x) π(b|x) (Q_h(x, b) − V_h(x)).
    """
    policy = AugmentedPolicy.from_logits(layered, _augmented_logits(layered, logits))
    occupancy = node_distribution(layered, policy, memory_budget=memory_budget)
    q_values, values = return_values(layered, policy, memory_budget=memory_budget)
    return [
        _softmax_score_expectation(occupancy[h], policy.probs[h], q_values[h] - values[h][:, None])
        for h in range(layered.horizon)
    ]


def expected_return_gradient(
    mdp: FiniteMDP, policy: SoftmaxPolicy | npt.ArrayLike, *, memory_budget: MemoryBudget = None
) -> np.ndarray:
    """Exact ∇_v v^{π_v}_{r,1}(P_1) for a softmax Markov policy (the policy gradient theorem); ``(H, S, A)``
    indexed ``[h, s, b]``. ``policy``: a :class:`SoftmaxPolicy` or its parameters v ``(H, S, A)``."""
    logits = _softmax_parameters(mdp, policy)
    markov = MarkovPolicy(softmax(logits))
    distribution = state_distribution(mdp, markov, memory_budget=memory_budget)
    values = np.zeros(mdp.n_states)
    gradient = np.empty_like(logits)
    for h in range(mdp.horizon - 1, -1, -1):
        q_values = mdp.expected_reward + mdp.transition @ values
        new_values = np.sum(markov.probs[h] * q_values, axis=1)
        gradient[h] = _softmax_score_expectation(distribution[h], markov.probs[h], q_values - new_values[:, None])
        values = new_values
    return gradient


def _gradient(parameter: torch.Tensor) -> np.ndarray:
    """What ``backward()`` accumulated on a leaf tensor that requires grad, as a numpy copy."""
    assert parameter.grad is not None  # backward() sets the gradient of every leaf that requires grad
    return parameter.grad.numpy().copy()


def _torch_forward(layered: LayeredMDP, layer_probs):
    """Violation probability and return as torch scalars, through the exact forward pass.

    ``layer_probs(h)`` returns the torch ``(n_h, A)`` policy table of layer h.
    """
    import torch

    distribution = torch.tensor(np.asarray(layered.initial), dtype=torch.float64)
    expected_return = torch.zeros((), dtype=torch.float64)
    for h in range(layered.horizon):
        probs = layer_probs(h)
        rewards = torch.tensor(layered.expected_reward(h), dtype=torch.float64)
        expected_return = expected_return + torch.sum(distribution[:, None] * probs * rewards)
        flow = (distribution[:, None] * probs).reshape(-1)
        matrix = layered.transitions[h].tocoo()
        rows = torch.tensor(matrix.row, dtype=torch.long)
        columns = torch.tensor(matrix.col, dtype=torch.long)
        weights = torch.tensor(matrix.data, dtype=torch.float64)
        distribution = torch.zeros(matrix.shape[1], dtype=torch.float64).index_add(0, columns, flow[rows] * weights)
    violated = torch.tensor(layered.violated)
    return distribution[violated].sum(), expected_return


def violation_probability_gradient_autograd(
    mdp: FiniteMDP,
    policy: SoftmaxPolicy | npt.ArrayLike,
    costs: CostsLike,
    thresholds: ThresholdsLike | None = None,
    *,
    memory_budget: MemoryBudget = None,
) -> np.ndarray:
    """The same gradient as :func:`violation_probability_gradient`, by torch autograd; ``(H, S, A)``.

    Independent of Theorem 2: it differentiates the exact forward pass over the layered MDP.
    """
    import torch

    logits = _softmax_parameters(mdp, policy)
    layered = layered_mdp(mdp, as_costs(costs, thresholds, mdp), memory_budget=memory_budget)
    # The autograd tape keeps every layer's flow and indices: about 40 bytes per transition entry.
    check_within_budget(
        "the autograd tape of the forward pass",
        40.0 * sum(m.nnz for m in layered.transitions),
        memory_budget_bytes(memory_budget),
        advice="use violation_probability_gradient (Theorem 2)",
    )
    parameters = torch.tensor(logits, dtype=torch.float64, requires_grad=True)
    probs = torch.softmax(parameters, dim=-1)
    states = [torch.tensor(layer.states, dtype=torch.long) for layer in layered.layers]
    probability, _ = _torch_forward(layered, lambda h: probs[h][states[h]])
    probability.backward()
    return _gradient(parameters)


def augmented_violation_probability_gradient_autograd(
    layered: LayeredMDP, logits: Sequence[npt.ArrayLike], *, memory_budget: MemoryBudget = None
) -> list[np.ndarray]:
    """:func:`augmented_violation_probability_gradient` by torch autograd; one ``(n_h, A)`` array per layer."""
    import torch

    check_within_budget(
        "the autograd tape of the forward pass",
        40.0 * sum(m.nnz for m in layered.transitions),
        memory_budget_bytes(memory_budget),
        advice="use augmented_violation_probability_gradient",
    )
    parameters = [torch.tensor(table, requires_grad=True) for table in _augmented_logits(layered, logits)]
    probability, _ = _torch_forward(layered, lambda h: torch.softmax(parameters[h], dim=-1))
    probability.backward()
    return [_gradient(p) for p in parameters]


def expected_return_gradient_autograd(
    mdp: FiniteMDP, policy: SoftmaxPolicy | npt.ArrayLike, *, memory_budget: MemoryBudget = None
) -> np.ndarray:
    """:func:`expected_return_gradient` by torch autograd through the forward pass; ``(H, S, A)``."""
    import torch

    logits = _softmax_parameters(mdp, policy)
    check_within_budget(
        "the autograd tape of the forward pass",
        64.0 * logits.size + 16.0 * mdp.transition.size,
        memory_budget_bytes(memory_budget),
        advice="use expected_return_gradient",
    )
    parameters = torch.tensor(logits, dtype=torch.float64, requires_grad=True)
    probs = torch.softmax(parameters, dim=-1)
    transition = torch.tensor(mdp.transition)
    rewards = torch.tensor(mdp.expected_reward)
    distribution = torch.tensor(mdp.initial)
    total = torch.zeros((), dtype=torch.float64)
    for h in range(mdp.horizon):
        total = total + torch.sum(distribution[:, None] * probs[h] * rewards)
        distribution = torch.einsum("s,sa,sat->t", distribution, probs[h], transition)
    total.backward()
    return _gradient(parameters)
