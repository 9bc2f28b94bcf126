"""The C-CMDP dual path, the smallest violation and cost-augmented policies, streamed on the dense cost lattice.

The layered MDP of :mod:`clhf_exact.engine.augmented` holds every layer's CSR transition matrix; on large problems that is
most of the memory (14.6 GB for the 20×20 lake with N = 2, H = 200). Here the same quantities run layer by layer
on the lattice of :mod:`clhf_exact.engine.lattice`: a layer is ``(S, P_h)`` plus a VIOLATED vector ``(S,)``, and each
layer's transitions are rebuilt from the per-increment blocks B_u ``(S·A, S)`` (:func:`clhf_exact.engine.lattice.pair_matrices`)
and the shift of the lattice offsets, so nothing of size (nodes × successors) is kept. What persists across layers
is O(nodes): one int8 action per node and policy, and a mixing share on the nodes where the two policies mixed at
λ* differ. The lattice collapses per axis (an axis n whose constraint can no longer violate sits at its sentinel),
which the layered MDP does only when every axis is decided.

Exactness is that of :mod:`clhf_exact.solvers.lagrangian`: the same lexicographic backward induction (maximise the primary
objective, ties within :data:`~clhf_exact.solvers.lagrangian.TIE_TOLERANCE` broken by the secondary one), the same
breakpoint search (:func:`~clhf_exact.solvers.lagrangian.breakpoint_search`), the same folding of the two policies at λ*
into one cost-augmented policy by their occupancies, and an exact re-evaluation by a forward pass. The lattice node
of (h, s, C_h) stands for every C_h with the same undecided offsets; two histories in one node have the same future
(violation depends on C only through those offsets), so an optimal policy on the lattice is optimal over all
history-dependent policies, as on the layered MDP.

Shapes: layer arrays ``(S, P_h, m)`` with m columns (k policies, or their returns and violations), per-(s, a)
arrays ``(S, A)``, policy tables ``(k, S, P_h)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import scipy.sparse as sp

from clhf_exact.engine.lattice import CostLattice, pair_matrices
from clhf_exact.engine.lattice_policy import LatticePolicy, forward, outcomes
from clhf_exact.solvers.lagrangian import (
    _SAFEST,
    LESS_VIOLATION,
    MAX_ITERATIONS,
    TIE_TOLERANCE,
    DualSolution,
    _lagrangian_objectives,
    breakpoint_search,
)


def _reward_scale(lattice: CostLattice) -> float:
    return max(1.0, lattice.horizon * float(np.max(np.abs(lattice.mdp.expected_reward))))


@dataclasses.dataclass(frozen=True, eq=False)
class LatticeGreedy:
    """A deterministic policy on the lattice from backward induction (the lattice twin of
    :class:`clhf_exact.solvers.lagrangian.GreedyPolicy`): per layer, int8 actions ``(S, P_h)`` and ``(S,)`` on VIOLATED."""

    lattice: CostLattice
    lam: float
    actions: tuple
    violated_actions: tuple
    value: float
    violation_probability: float

    @property
    def lagrangian(self) -> float:
        return self.value - self.lam * self.violation_probability

    def policy(self) -> LatticePolicy:
        return LatticePolicy(self.lattice, self.actions, None, None, self.violated_actions, None, None)


class LatticeSweeps:
    """Batched lexicographic backward inductions on the lattice (:meth:`clhf_exact.solvers.lagrangian._Sweeps.run`)."""

    #: The breakpoint search probes the crossing λ alone: here a sweep's work is linear in its number of λ (measured:
    #: two cost 2.3× one on the 20×20 lake), so the regula falsi point does not pay for itself as it does on the
    #: layered MDP (20×20, H = 200, δ = 1e-6: 9 single sweeps in 2.0–2.6 s against 8 double ones in 3.1–3.4 s).
    chord_probes = False

    def __init__(self, lattice: CostLattice):
        self.lattice = lattice
        self.count = 0
        self._scale = _reward_scale(lattice)
        backward, _, full = pair_matrices(lattice)
        n_states, n_actions = lattice.mdp.n_states, lattice.mdp.n_actions
        # Rows reordered from s·A + a to a·S + s, and the increments side by side: one product per layer and half
        # (returns, violations) gives every action value, action-major.
        order = (np.arange(n_states)[None, :] * n_actions + np.arange(n_actions)[:, None]).ravel()
        reward = np.ascontiguousarray(lattice.mdp.expected_reward.T)  # (A, S), rows a·S + s once flattened
        # r(s, a) as one more column, last in each row, against a row of ones below the gathered returns: the
        # product then adds the reward after the row's sum, as a separate addition would, bit for bit, and a layer
        # costs one numpy pass fewer (the layers are small and many).
        reward_column = sp.csr_matrix(reward.reshape(-1, 1))
        stacked = sp.hstack(backward, format="csr")[order]
        # The returns take the reward column, the violations the same rows without it: two products of one half
        # each, so that both halves of the action values come out contiguous (no copies before the choice).
        self._stacked = sp.hstack([stacked, reward_column], format="csr")
        self._stacked_violations = stacked
        self._full_backward = sp.hstack([full.T.tocsr()[order], reward_column], format="csr")

    def run_less_violating(self, lams: np.ndarray) -> list[LatticeGreedy]:
        return self.run(_lagrangian_objectives(lams, LESS_VIOLATION), np.asarray(lams, dtype=np.float64))

    def run(self, objectives: np.ndarray, lams: np.ndarray) -> list[LatticeGreedy]:
        """k backward inductions in one sweep; ``objectives`` ``(k, 4)`` rows (a, b, c, d) as in
        :meth:`clhf_exact.solvers.lagrangian._Sweeps.run`."""
        lattice = self.lattice
        mdp = lattice.mdp
        n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, lattice.horizon
        k = len(objectives)
        self.count += 1
        a, b, c, d = (objectives[:, i] for i in range(4))
        tolerance = TIE_TOLERANCE * (np.abs(a) * self._scale + np.abs(b))
        ones = np.ones((1, k))
        # Returns and violations to go of the k policies, each (S, k, P_{h+1}).
        returns_to_go = np.zeros((n_states, k, lattice.box(horizon)))
        violations_to_go = np.zeros((n_states, k, lattice.box(horizon)))
        violated_return = np.zeros((n_states, k))
        violated_ones = np.ones((n_states, k))
        # Filled from the last layer back.
        actions: list[Any] = [None] * horizon
        violated_actions: list[Any] = [None] * horizon
        a_column, b_column, c_column, d_column, tolerance_column = (x[:, None] for x in (a, b, c, d, tolerance))
        # The breakpoint search's objective (1, −λ, 0, −1) has a cheaper exact form (:func:`_choose_less_violating`).
        less_violating = bool(np.all(a == 1) and np.all(c == 0) and np.all(d == -1))
        # The safest policy's objective (0, −1, 1, 0) too (:func:`_choose_safest`).
        safest = bool(np.all(a == 0) and np.all(b == -1) and np.all(c == 1) and np.all(d == 0))
        for h in range(horizon - 1, -1, -1):
            # VIOLATED nodes: violation 1 whatever the policy, so both objectives see only the return.
            q_violated = (self._full_backward @ np.vstack([violated_return, ones])).reshape(n_actions, n_states, k)
            if less_violating:
                # _choose's secondary objective 0·R − 1 is the same for every action: the first candidate wins.
                primary = q_violated + b
                chosen_violated = np.argmax(primary >= primary.max(axis=0) - tolerance, axis=0)
            else:
                chosen_violated = _choose(a * q_violated + b, c * q_violated + d, tolerance)
            size = lattice.box(h)
            # [a, s, policy j, node]: the action axis first (reductions over it are elementwise) and the nodes last
            # (contiguous runs).
            gathered_returns = _gather_columns(lattice, h, returns_to_go, violated_return, reward_row=True)
            gathered_violations = _gather_columns(lattice, h, violations_to_go, violated_ones, reward_row=False)
            shape = (n_actions, n_states, k, size)
            q_return = (self._stacked @ gathered_returns).reshape(shape)
            q_violation = (self._stacked_violations @ gathered_violations).reshape(shape)
            if less_violating:
                chosen, returns_to_go, violations_to_go = _choose_less_violating(
                    q_return, q_violation, b_column, tolerance_column
                )
            elif safest:
                chosen, returns_to_go, violations_to_go = _choose_safest(q_return, q_violation, tolerance_column)
            else:
                chosen = _choose(
                    a_column * q_return + b_column * q_violation,
                    c_column * q_return + d_column * q_violation,
                    tolerance_column,
                )
                returns_to_go = np.take_along_axis(q_return, chosen[None], axis=0)[0]
                violations_to_go = np.take_along_axis(q_violation, chosen[None], axis=0)[0]
            violated_return = np.take_along_axis(q_violated, chosen_violated[None], axis=0)[0]
            actions[h] = chosen.transpose(1, 0, 2).astype(np.int8, order="C")
            violated_actions[h] = chosen_violated.T.astype(np.int8, order="C")
        mass, violated = lattice.initial_layer()
        returns = np.einsum("sp,sjp->j", mass, returns_to_go) + violated @ violated_return
        violations = np.einsum("sp,sjp->j", mass, violations_to_go) + violated.sum()
        for table in actions + violated_actions:
            table.setflags(write=False)
        return [
            LatticeGreedy(
                lattice,
                float(lams[j]),
                tuple(table[j] for table in actions),
                tuple(table[j] for table in violated_actions),
                float(returns[j]),
                float(min(1.0, max(0.0, violations[j]))),
            )
            for j in range(k)
        ]


def _gather_columns(
    lattice: CostLattice, h: int, values: np.ndarray, violated_values: np.ndarray, *, reward_row: bool
) -> np.ndarray:
    """Per increment u (stacked), the values V_{h+1} ``(S, k, P_{h+1})`` (VIOLATED ``(S, k)``) of the node reached
    from each node of layer h by u: ``(U·S, k·P_h)``, and with ``reward_row`` one row of ones below them, which takes
    the reward column of :class:`LatticeSweeps` (``(U·S + 1, k·P_h)``). One slice copy per run of the gather index
    (:meth:`CostLattice.gathered`)."""
    n_states, k = values.shape[:2]
    size = lattice.box(h)
    n_increments = len(lattice.increments)
    flat = np.empty(n_increments * n_states * k * size + (k * size if reward_row else 0))
    gathered = flat[: n_increments * n_states * k * size].reshape(n_increments, n_states * k, size)
    # The k columns as more rows: the gather works on any rows, here S·k of them.
    rows, violated_rows = values.reshape(n_states * k, -1), violated_values.reshape(-1)
    for u in range(n_increments):
        lattice.gathered(h, u, rows, violated_rows, gathered[u])
    if reward_row:
        flat[n_increments * n_states * k * size :] = 1.0
    return flat.reshape(-1, k * size)


def _choose_less_violating(
    q_return: np.ndarray, q_violation: np.ndarray, minus_lam: np.ndarray, tolerance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_choose` for the objectives (1, −λ, 0, −1) on ``(A, S, k, P)`` action values, action by action (a few
    elementwise passes instead of an argmax and a gather over the action axis; measured 1.5–2× faster): among the
    actions within the tolerance of max R − λP, the first of least P. Returns the chosen ``(S, k, P)`` and the
    return and violation ``(S, k, P)`` each that it picks."""
    n_actions = q_return.shape[0]
    if np.any(minus_lam):
        primary = np.multiply(q_violation, minus_lam)
        primary += q_return
    else:
        # λ = 0 (the first sweep of every solve): R − 0·P is R, bit for bit (P ≥ 0, and R + (−0.0) = R).
        primary = q_return
    threshold = primary.max(axis=0)
    threshold -= tolerance
    chosen = np.zeros(threshold.shape, dtype=np.int8)
    best_return = q_return[0].copy()
    best_violation = np.where(primary[0] >= threshold, q_violation[0], np.inf)
    candidate, better = np.empty(threshold.shape, dtype=bool), np.empty(threshold.shape, dtype=bool)
    for action in range(1, n_actions):
        np.greater_equal(primary[action], threshold, out=candidate)
        np.less(q_violation[action], best_violation, out=better)
        better &= candidate
        np.copyto(chosen, action, where=better)
        np.copyto(best_return, q_return[action], where=better)
        np.copyto(best_violation, q_violation[action], where=better)
    return chosen, best_return, best_violation


def _choose_safest(
    q_return: np.ndarray, q_violation: np.ndarray, tolerance: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_choose` for the safest policy's objectives (0, −1, 1, 0) on ``(A, S, k, P)`` action values, action by
    action as in :func:`_choose_less_violating`: among the actions within the tolerance of the least violation, the
    first of largest return; the chosen ``(S, k, P)`` and its return and violation ``(S, k, P)`` each."""
    threshold = q_violation.min(axis=0) + tolerance
    n_actions = q_return.shape[0]
    chosen = np.zeros(threshold.shape, dtype=np.int8)
    best_violation = q_violation[0].copy()
    best_return = np.where(q_violation[0] <= threshold, q_return[0], -np.inf)
    for action in range(1, n_actions):
        better = (q_violation[action] <= threshold) & (q_return[action] > best_return)
        chosen[better] = action
        np.copyto(best_return, q_return[action], where=better)
        np.copyto(best_violation, q_violation[action], where=better)
    return chosen, best_return, best_violation


def _choose(primary: np.ndarray, secondary: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """The lexicographic choice over the leading action axis of ``(A, ..., k)`` arrays: among the actions within
    ``tolerance`` ``(k,)`` of the largest primary objective, the first of largest secondary objective."""
    candidates = primary >= primary.max(axis=0) - tolerance
    return np.argmax(np.where(candidates, secondary, -np.inf), axis=0)


def _deterministic_probs(policies: list[LatticeGreedy], n_actions: int):
    choices = np.arange(n_actions, dtype=np.int8)

    def layer_probs(h: int):
        actions = np.stack([policy.actions[h] for policy in policies], axis=-1)  # (S, P_h, k)
        violated = np.stack([policy.violated_actions[h] for policy in policies], axis=-1)  # (S, k)
        return (
            (actions[:, None, :, :] == choices[None, :, None, None]).astype(np.float64),
            (violated[:, None, :] == choices[None, :, None]).astype(np.float64),
        )

    return layer_probs


def mix(low: LatticeGreedy, high: LatticeGreedy, weight: float) -> LatticePolicy:
    """One lattice policy whose occupancy is (1 − w)·occupancy(low) + w·occupancy(high): at each node where the two
    differ, ``high`` is played with the probability w·d⁺_h / ((1 − w)·d⁻_h + w·d⁺_h) of having arrived under it
    (:func:`clhf_exact.solvers.lagrangian.mix`), computed layer by layer in one forward pass of both."""
    lattice = low.lattice
    horizon = lattice.horizon
    shares: list[Any] = [None] * horizon
    violated_shares: list[Any] = [None] * horizon

    def record(h: int, mass: np.ndarray, violated: np.ndarray) -> None:
        low_flow, high_flow = (1.0 - weight) * mass[:, :, 0], weight * mass[:, :, 1]
        total = low_flow + high_flow
        differ = (low.actions[h] != high.actions[h]) & (total > 0)
        indices = np.flatnonzero(differ)
        share = high_flow.ravel()[indices] / total.ravel()[indices]
        for array in (indices, share):
            array.setflags(write=False)
        shares[h] = (indices, share)
        low_violated, high_violated = (1.0 - weight) * violated[:, 0], weight * violated[:, 1]
        total_violated = low_violated + high_violated
        violated_share = np.divide(
            high_violated,
            total_violated,
            out=np.zeros_like(total_violated),
            where=(total_violated > 0) & (low.violated_actions[h] != high.violated_actions[h]),
        )
        violated_share.setflags(write=False)
        violated_shares[h] = violated_share

    _, violated, occupancy = forward(lattice, _deterministic_probs([low, high], lattice.mdp.n_actions), 2, record)
    # The two policies' expected costs come out of the same pass (the dual path reports their mixture as the
    # solver's own numbers, next to the mixed policy's independent re-evaluation).
    costs = outcomes(lattice, occupancy, violated)[2] @ np.array([1.0 - weight, weight])
    costs.setflags(write=False)
    return LatticePolicy(
        lattice,
        low.actions,
        high.actions,
        tuple(shares),
        low.violated_actions,
        high.violated_actions,
        tuple(violated_shares),
        costs,
    )


def solve_dual(
    lattice: CostLattice, delta: float, *, max_iterations: int = MAX_ITERATIONS
) -> DualSolution[LatticePolicy, LatticeGreedy]:
    """:func:`clhf_exact.solvers.lagrangian.solve_dual` on the lattice: the C-CMDP optimum, its λ*, and the optimal policy as a
    :class:`LatticePolicy` (``low``/``high`` are :class:`LatticeGreedy`)."""
    return breakpoint_search(LatticeSweeps(lattice), _reward_scale(lattice), delta, mix, max_iterations)


def safest_policy(lattice: CostLattice) -> LatticeGreedy:
    """:func:`clhf_exact.solvers.lagrangian.safest_policy` on the lattice: least violation, then largest return."""
    return LatticeSweeps(lattice).run(_SAFEST, np.array([np.inf]))[0]
