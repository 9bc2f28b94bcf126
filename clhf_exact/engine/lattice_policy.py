"""Policies on the nodes of the dense cost lattice and their streamed evaluation (one layer in memory at a time).

:class:`LatticePolicy` is what the DUAL path returns on the lattice (:mod:`clhf_exact.solvers.lattice_dual`);
:func:`forward` runs k policies forward layer by layer, :func:`policy_outcomes` is the exact re-evaluation of one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from fractions import Fraction
from typing import Any, cast

import numpy as np

from clhf_exact.engine.lattice import CostLattice, advance_batched, pair_matrices


@dataclasses.dataclass(frozen=True, eq=False)
class LatticePolicy:
    """A cost-augmented policy π_h(a | s, C_h) on the nodes of a :class:`~clhf_exact.engine.lattice.CostLattice`: the
    mixture, node by node, of two deterministic policies ``low`` and ``high`` (``high`` None: deterministic).

    Attributes:
        lattice: the lattice whose nodes index the tables.
        low, high: per layer h = 0..H-1, int8 ``(S, P_h)``: the action of each policy on each lattice node.
        shares: per layer, ``(flat indices into (S, P_h), probabilities)`` of playing ``high`` on the nodes where
            the two differ and the mixture has mass (elsewhere ``low`` is played).
        violated_low, violated_high: per layer, int8 ``(S,)``: the actions on the VIOLATED nodes.
        violated_shares: per layer, float ``(S,)``: the probability of ``violated_high`` there.
        mixed_costs: for a mixture, (1 − w)·v_c(low) + w·v_c(high) ``(N,)`` from the pass that computed the shares.
    """

    lattice: CostLattice
    low: tuple
    high: tuple | None
    shares: tuple | None
    violated_low: tuple
    violated_high: tuple | None
    violated_shares: tuple | None
    mixed_costs: np.ndarray | None = None

    is_lattice_policy = True

    @property
    def horizon(self) -> int:
        return len(self.low)

    def _mixture(self) -> tuple[tuple, tuple, tuple]:
        """``shares``, ``violated_high`` and ``violated_shares`` of a mixture (``high`` not None): the policies
        of :func:`~clhf_exact.solvers.lattice_dual.mix` and of a saved mixture set all four together."""
        return cast(tuple, self.shares), cast(tuple, self.violated_high), cast(tuple, self.violated_shares)

    def layer_probs(self, h: int) -> tuple[np.ndarray, np.ndarray]:
        """π_h on layer h: ``(S, A, P_h)`` on the lattice nodes and ``(S, A)`` on the VIOLATED nodes."""
        n_actions = self.lattice.mdp.n_actions
        choices = np.arange(n_actions, dtype=np.int8)[None, :, None]
        probs = (self.low[h][:, None, :] == choices).astype(np.float64)
        violated = (self.violated_low[h][:, None] == choices[:, :, 0]).astype(np.float64)
        if self.high is not None:
            shares, violated_high, violated_shares = self._mixture()
            indices, share = shares[h]
            n_states, size = self.low[h].shape
            s, i = np.divmod(indices, size)
            probs[s, self.low[h].ravel()[indices], i] -= share
            probs[s, self.high[h].ravel()[indices], i] += share
            rows = np.arange(len(violated))
            violated[rows, self.violated_low[h]] -= violated_shares[h]
            violated[rows, violated_high[h]] += violated_shares[h]
        return probs, violated

    def node(self, h: int, s: int, C: float | Fraction | Sequence[Any] | np.ndarray) -> tuple[int, int | None]:
        """``(s, lattice index)`` of the node (h, s, C_h), index None for the VIOLATED node; ``C`` as in
        :meth:`clhf_exact.policy.AugmentedPolicy.action_probabilities` (real cumulative costs, read exactly)."""
        from clhf_exact.policy import _integer_cumulative, _step_and_states

        lattice = self.lattice
        h, states, _ = _step_and_states(h, s, self.horizon, lattice.mdp.n_states)
        costs = lattice.costs
        integer = _integer_cumulative(C, 1, costs.n_constraints, costs.scale, True)[0]
        offsets = integer - h * lattice.low
        if np.any(offsets % lattice.steps) or np.any(offsets < 0):
            raise ValueError(f"C: (h, s, C) = ({h}, {int(states[0])}, {C}) is not reachable under any policy")
        offsets //= lattice.steps
        if np.any(offsets > lattice.top):
            return int(states[0]), None
        index = []
        for n, j in enumerate(offsets):
            lo, hi = lattice.windows[h, n]
            if j > hi:
                raise ValueError(f"C: (h, s, C) = ({h}, {int(states[0])}, {C}) is not reachable under any policy")
            index.append(0 if j < lo else int(j - lo + 1))
        return int(states[0]), int(np.ravel_multi_index(index, lattice.dims(h)))

    def action_probabilities(self, h: int, s: int, C: float | Fraction | Sequence[Any] | np.ndarray) -> np.ndarray:
        """π_h(· | s, C_h = C), shape ``(A,)`` (one state; h is 0..H-1, C the real cumulative cost before step h)."""
        state, index = self.node(h, s, C)
        n_actions = self.lattice.mdp.n_actions
        row = np.zeros(n_actions)
        if index is None:
            row[self.violated_low[h][state]] = 1.0
            if self.high is not None:
                _, violated_high, violated_shares = self._mixture()
                share = violated_shares[h][state]
                row[self.violated_low[h][state]] -= share
                row[violated_high[h][state]] += share
            return row
        row[self.low[h][state, index]] = 1.0
        if self.high is not None:
            indices, shares = self._mixture()[0][h]
            flat = state * self.low[h].shape[1] + index
            found = np.searchsorted(indices, flat)
            if found < len(indices) and indices[found] == flat:
                row[self.low[h][state, index]] -= shares[found]
                row[self.high[h][state, index]] += shares[found]
        return row

    def histories_probabilities(self, h: int, states: np.ndarray, cumulative: np.ndarray) -> np.ndarray:
        """π_h(· | s, C_h) of K histories at once, ``(K, A)`` (what :meth:`action_probabilities` gives for each).

        Args:
            h: the step, 0..H-1.
            states: S_h ``(K,)``.
            cumulative: the integer cumulative costs D·C_h ``(K, N)`` (D = ``costs.scale``), as sampling carries
                them along trajectories; each history must be reachable (sampled trajectories always are).
        """
        lattice = self.lattice
        probs, violated_probs = self.layer_probs(h)
        offsets = (np.asarray(cumulative, dtype=np.int64) - h * lattice.low) // lattice.steps
        violated = np.any(offsets > lattice.top, axis=1)
        dims = lattice.dims(h)
        # Per axis, the sentinel 0 below the window (that axis can no longer violate), else the offset's slot; a
        # VIOLATED history's slots are clipped only to keep the index in range (its row comes from violated_probs).
        parts = tuple(
            np.clip(
                np.where(offsets[:, n] < lattice.windows[h, n, 0], 0, offsets[:, n] - lattice.windows[h, n, 0] + 1),
                0,
                size - 1,
            )
            for n, size in enumerate(dims)
        )
        index = np.ravel_multi_index(parts, dims)
        return np.where(violated[:, None], violated_probs[states], probs[states, :, index])

    def sample(self, rng: np.random.Generator, h: int, s: int, C: float | Fraction | Sequence[Any] | np.ndarray) -> int:
        """Draw A_h ~ π_h(· | s, C)."""
        from clhf_exact.policy import _sample

        return _sample(rng, self.action_probabilities(h, s, C))

    def act(self, h: int, s: int, C: float | Fraction | Sequence[Any] | np.ndarray) -> int:
        """The most probable action under π_h(· | s, C) (lowest index among ties)."""
        return int(np.argmax(self.action_probabilities(h, s, C)))


def forward(
    lattice: CostLattice,
    layer_probs: Callable[..., tuple[np.ndarray, np.ndarray]],
    k: int,
    on_layer: Callable[..., object] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward induction of k policies on the lattice, one layer in memory.

    Args:
        layer_probs: ``layer_probs(h)`` → ``(S, A, P_h, k)`` and ``(S, A, k)``: the policies on layer h's lattice and
            VIOLATED nodes.
        on_layer: if given, called as ``on_layer(h, mass (S, P_h, k), violated (S, k))`` before each step.

    Returns:
        The final masses ``(S, P_H, k)``, the final VIOLATED masses ``(S, k)`` and the occupancy summed over layers
        and nodes ``(S, A, k)``.
    """
    mdp = lattice.mdp
    n_states, n_actions = mdp.n_states, mdp.n_actions
    _, forward_blocks, full = pair_matrices(lattice)
    start, start_violated = lattice.initial_layer()
    mass = np.repeat(start[:, :, None], k, axis=2)
    violated = np.repeat(start_violated[:, None], k, axis=1)
    occupancy = np.zeros((n_states, n_actions, k))
    for h in range(lattice.horizon):
        if on_layer is not None:
            on_layer(h, mass, violated)
        probs, violated_probs = layer_probs(h)
        flow = mass[:, None, :, :] * probs
        violated_flow = violated[:, None, :] * violated_probs
        flat = flow.reshape(n_states * n_actions, -1)
        # The sum over the layer's nodes by einsum: numpy's reduction over the middle axis of (S, A, P_h, k) runs
        # k-long inner loops (~40% of a pass), and a BLAS product with a 0/1 selector stalls on busy cores.
        occupancy += np.einsum("sapk->sak", flow) + violated_flow
        mass, violated = advance_batched(lattice, h, [matrix @ flat for matrix in forward_blocks], k)
        violated += full @ violated_flow.reshape(n_states * n_actions, k)
    return mass, violated, occupancy


def outcomes(
    lattice: CostLattice, occupancy: np.ndarray, violated: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns ``(k,)``, violation probabilities ``(k,)`` and expected costs ``(N, k)`` from a :func:`forward` pass's
    occupancy ``(S, A, k)`` and final VIOLATED masses ``(S, k)`` (the final lattice nodes are all SAFE)."""
    mdp = lattice.mdp
    per_pair = np.einsum("sat,nsat->nsa", mdp.transition, lattice.costs.values)
    return (
        np.einsum("sak,sa->k", occupancy, mdp.expected_reward),
        np.clip(violated.sum(axis=0), 0.0, 1.0),
        np.einsum("sak,nsa->nk", occupancy, per_pair),
    )


def policy_occupancy(lattice: CostLattice, policy: LatticePolicy) -> tuple[np.ndarray, float]:
    """The occupancy of a :class:`LatticePolicy` summed over layers and nodes, ``(S, A)``, and its P^π(ν(T) > 0), by
    one streamed forward pass."""
    if policy.lattice is not lattice:
        raise ValueError("policy: expected a lattice policy on this lattice")

    def layer_probs(h: int):
        probs, violated = policy.layer_probs(h)
        return probs[..., None], violated[..., None]

    _, violated, occupancy = forward(lattice, layer_probs, 1)
    return occupancy[:, :, 0], float(min(1.0, max(0.0, violated.sum())))


def policy_outcomes(lattice: CostLattice, policy: LatticePolicy) -> tuple[float, float, np.ndarray]:
    """The return, P^π(ν(T) > 0) and the expected costs ``(N,)`` of a :class:`LatticePolicy`, by one forward pass
    (the exact re-evaluation)."""
    occupancy, violation = policy_occupancy(lattice, policy)
    value, _, costs = outcomes(lattice, occupancy[:, :, None], np.zeros((1, 1)))
    return float(value[0]), violation, costs[:, 0]
