"""Policies: tabular Markov π_h(a | s) and cost-augmented π_h(a | s, C_h), with softmax parameterisations.

A Markov policy is a table ``(H, S, A)``. A cost-augmented policy (Remark 2: "the theorem holds even if a
policy dependent on C_h is used") is a table over the nodes (h, s, C_h) of a
:class:`~clhf_exact.engine.augmented.LayeredMDP`: one ``(n_h, A)`` array per layer h = 0..H-1. Markov policies
on that augmented state suffice for the C-CMDP optimum over all history-dependent policies.

Reading a policy: both kinds answer ``action_probabilities(h, s, C)``, ``sample(rng, h, s, C)``, ``act(h, s, C)``
and ``table()`` with the same arguments (a Markov policy ignores C). **Indexing**: the step ``h`` is the code's
0..H-1, the paper's step h+1 (the paper's π_1 is ``h = 0``); ``s`` is a state index in [0, S); ``C`` is the real
cumulative cost C_h = Σ_{h' < h} c(s_{h'}, a_{h'}, s_{h'+1}) of the steps already taken (so C = 0 at h = 0), a
number for N = 1 or a sequence of N numbers, :class:`fractions.Fraction`, int or float. It is read exactly on
the grid k/D of :attr:`Costs.scale <clhf_exact.costs.Costs.scale>`: a ``Fraction`` must lie on it, and a float is
read as the nearest k/D when it is within 1e-6/D of it (a float sum of the step costs is, its round-off being far
smaller), otherwise it raises.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Iterable, Sequence
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, cast, overload

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import (
    adopting,
    are_probability_rows,
    as_float_array,
    as_index_array,
    check_mdp,
    check_positive_int,
    check_probability_rows,
    check_rng,
    fold_last_axis,
)
from clhf_exact.budget import MemoryBudget, check_within_budget
from clhf_exact.budget import memory_budget as memory_budget_bytes

if TYPE_CHECKING:
    from clhf_exact.engine.augmented import LayeredMDP
    from clhf_exact.engine.lattice import CostLattice
    from clhf_exact.mdp import FiniteMDP

    class _OnCostLattice(Protocol):
        # A policy on the dense cost lattice as as_policy reads it: its class, LatticePolicy, lives in
        # clhf_exact.engine.lattice_policy, which imports this module, so it cannot be named here.
        @property
        def is_lattice_policy(self) -> bool: ...
        @property
        def lattice(self) -> CostLattice: ...

    _LatticePolicy = TypeVar("_LatticePolicy", bound=_OnCostLattice)


#: Peak bytes per entry of a policy table while a policy is constructed: the caller's table, the validated copy, the
#: softmax temporaries (shifted logits, exponentials, quotient) and the row checks.
POLICY_BYTES_PER_ENTRY = 40
#: Tables below this many bytes are not checked against the budget (reading the budget costs ~0.1 ms).
_UNCHECKED_BYTES = 1 << 26


def check_policy_size(what: str, n_entries: int, memory_budget: MemoryBudget = None) -> None:
    """Refuse, before allocating, a policy table of ``n_entries`` entries whose construction would exceed the memory
    budget (:mod:`clhf_exact.budget`); small tables pass unchecked unless ``memory_budget`` is given."""
    needed = POLICY_BYTES_PER_ENTRY * int(n_entries)
    if memory_budget is None and needed < _UNCHECKED_BYTES:
        return
    check_within_budget(
        f"{what} ({int(n_entries):,} entries)",
        needed,
        memory_budget_bytes(memory_budget),
        advice="use a smaller horizon or problem",
    )


def softmax(logits: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax over ``axis``."""
    logits = np.asarray(logits)
    if not np.issubdtype(logits.dtype, np.floating):  # integer logits: exp needs a float array to write into
        logits = logits.astype(np.float64)
    if logits.ndim and axis in (-1, logits.ndim - 1):
        # Folded by columns for a short action axis (fold_last_axis): the same floats, a third of the time.
        weights = logits - fold_last_axis(logits, np.maximum)[..., None]
        np.exp(weights, out=weights)
        weights /= fold_last_axis(weights, np.add)[..., None]
        return weights
    # In place on one new array (the same floats as exp, then divide, on fresh ones).
    weights = logits - np.max(logits, axis=axis, keepdims=True)
    np.exp(weights, out=weights)
    weights /= weights.sum(axis=axis, keepdims=True)
    return weights


@dataclasses.dataclass(frozen=True, eq=False)
class MarkovPolicy:
    """A tabular Markov policy π_h(a | s).

    Args:
        probs: shape ``(H, S, A)`` indexed ``[h, s, a]`` (h = 0..H-1 is the paper's step h+1); every row
            ``probs[h, s, :]`` is a probability vector.
    """

    probs: np.ndarray

    def __post_init__(self) -> None:
        check_policy_size("the Markov policy table (H, S, A)", np.size(self.probs))
        probs = as_float_array("policy", self.probs, (None, None, None))
        if 0 in probs.shape:
            raise ValueError(f"policy: expected shape (H, S, A) with H, S, A >= 1, got {probs.shape}")
        check_probability_rows("policy", probs, "policy[h, s, :]")
        object.__setattr__(self, "probs", probs)

    @property
    def horizon(self) -> int:
        return self.probs.shape[0]

    @classmethod
    def from_logits(cls, logits: np.ndarray, *, memory_budget: MemoryBudget = None) -> MarkovPolicy:
        """π_h(a | s) = softmax(logits[h, s, :]); ``logits`` has shape ``(H, S, A)``.

        ``memory_budget`` (here and in the other constructors): bytes the construction may take (default
        :func:`clhf_exact.budget.memory_budget`); past it a ``ValueError`` is raised before allocating.
        """
        check_policy_size("the Markov policy table (H, S, A)", np.size(logits), memory_budget)
        probs = softmax(as_float_array("logits", logits, (None, None, None), copy=False))
        with adopting(probs):  # made here: kept, not copied
            return cls(probs)

    @classmethod
    def uniform(cls, mdp: FiniteMDP, *, memory_budget: MemoryBudget = None) -> MarkovPolicy:
        """π_h(a | s) = 1/A."""
        check_mdp(mdp)
        check_policy_size(
            "the Markov policy table (H, S, A)", mdp.horizon * mdp.n_states * mdp.n_actions, memory_budget
        )
        return cls(np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions))

    @classmethod
    def deterministic(cls, actions: np.ndarray, n_actions: int, *, memory_budget: MemoryBudget = None) -> MarkovPolicy:
        """The policy that plays ``actions[h, s]`` (int ``(H, S)``, each in [0, n_actions)) with probability 1."""
        n_actions = check_positive_int("n_actions", n_actions)
        check_policy_size("the Markov policy table (H, S, A)", np.size(actions) * n_actions, memory_budget)
        actions = as_index_array("actions", actions, n_actions, ndim=2)
        return cls(np.eye(n_actions)[actions])

    def check_compatible(self, mdp: FiniteMDP) -> None:
        """Raise if the table is not ``(H, S, A)`` of ``mdp``."""
        check_mdp(mdp)
        expected = (mdp.horizon, mdp.n_states, mdp.n_actions)
        if self.probs.shape != expected:
            raise ValueError(f"policy: expected shape (H, S, A) = {expected} for this MDP, got {self.probs.shape}")

    def layer_probs(self, layered: LayeredMDP, h: int) -> np.ndarray:
        """π_h(· | s) for every node of layer h of ``layered``; shape ``(n_h, A)``."""
        return self.probs[h][layered.layers[h].states]

    def action_probabilities(self, h: int, s: int | npt.ArrayLike, C: object = None) -> np.ndarray:
        """π_h(· | s): shape ``(A,)`` for one state ``s``, ``(K, A)`` for states ``s`` ``(K,)``; ``C`` is ignored.

        ``h`` is 0..H-1 (the paper's step h+1), see the module docstring.
        """
        h, states, scalar = _step_and_states(h, s, self.horizon, self.probs.shape[1])
        probs = self.probs[h, states]
        return probs[0] if scalar else probs

    def sample(self, rng: np.random.Generator, h: int, s: int | npt.ArrayLike, C: object = None) -> int | np.ndarray:
        """Draw A_h ~ π_h(· | s): an int for one state, int64 ``(K,)`` for states ``(K,)``; ``C`` is ignored."""
        return _sample(rng, self.action_probabilities(h, s))

    def act(self, h: int, s: int | npt.ArrayLike, C: object = None) -> int | np.ndarray:
        """The most probable action under π_h(· | s) (lowest index among ties): an int, or int64 ``(K,)``."""
        return _mode(self.action_probabilities(h, s))

    def table(
        self,
        h: int | Iterable[int] | None = None,
        states: int | Iterable[int] | None = None,
        *,
        digits: int = 3,
        action_names: Sequence[str] | None = None,
        max_rows: int = 500,
    ) -> str:
        """π_h(a | s) as a text table, one row per (h, s) (``h`` and ``states``: an int or ints to restrict to).

        Raises ``ValueError`` past ``max_rows`` rows: restrict ``h``/``states`` or raise ``max_rows``.
        """
        steps = _selection("h", h, self.horizon)
        chosen = _selection("states", states, self.probs.shape[1])
        if len(steps) * len(chosen) > check_positive_int("max_rows", max_rows):
            raise ValueError(
                f"max_rows: the table has {len(steps) * len(chosen)} rows (h, s), more than {max_rows}; "
                "restrict h= or states=, or raise max_rows"
            )
        rows = [(str(step), str(state), self.probs[step, state]) for step in steps for state in chosen]
        return _format_table(("h", "s"), rows, self.probs.shape[2], digits, action_names, max_rows)


@dataclasses.dataclass(frozen=True, eq=False)
class SoftmaxPolicy:
    """A softmax Markov policy π_{v,h}(a | s) = softmax(v[h, s, :]) (the policy class π_v of Theorem 2).

    The value functions take it like any policy; the gradient functions
    (:func:`clhf_exact.engine.gradients.violation_probability_gradient`, :func:`~clhf_exact.engine.gradients.expected_return_gradient`)
    differentiate with respect to its parameters v.

    Args:
        logits: v, shape ``(H, S, A)`` indexed ``[h, s, a]``: real numbers, not probabilities.
    """

    logits: np.ndarray

    def __post_init__(self) -> None:
        check_policy_size("the softmax policy's logits (H, S, A)", np.size(self.logits))
        object.__setattr__(self, "logits", as_float_array("logits", self.logits, (None, None, None)))

    @classmethod
    def from_markov(cls, policy: MarkovPolicy) -> SoftmaxPolicy:
        """The softmax parameters v = log π of a Markov policy with full support (every probability > 0)."""
        if not isinstance(policy, MarkovPolicy):
            raise TypeError(f"policy: expected a MarkovPolicy, got {type(policy).__name__}")
        if np.any(policy.probs <= 0):
            index = tuple(int(i) for i in np.argwhere(policy.probs <= 0)[0])
            raise ValueError(f"policy: expected full support (softmax logits are finite), got probability 0 at {index}")
        return cls(np.log(policy.probs))

    @property
    def horizon(self) -> int:
        return self.logits.shape[0]

    def to_markov(self) -> MarkovPolicy:
        """π_v as a :class:`MarkovPolicy` ``(H, S, A)``."""
        return MarkovPolicy(softmax(self.logits))


@dataclasses.dataclass(frozen=True, eq=False)
class AugmentedPolicy:
    """A cost-augmented policy π_h(a | s, C_h), tabular over the nodes of a :class:`LayeredMDP`.

    Args:
        layered: the cost-augmented layered MDP whose nodes index the table.
        probs: one array per layer h = 0..H-1, shape ``(n_h, A)`` indexed ``[node, a]``.

    On a layered MDP built with ``collapse=True`` the decided nodes stand for every C_h with the same
    (h, s) whose violation is already certain (or impossible); the policy acts the same on all of them.
    """

    layered: LayeredMDP
    probs: tuple

    def __post_init__(self) -> None:
        horizon = self.layered.mdp.horizon
        if len(self.probs) != horizon:
            raise ValueError(f"policy: expected {horizon} layers of probabilities (h = 0..H-1), got {len(self.probs)}")
        check_policy_size("the cost-augmented policy tables (n_h, A)", sum(np.size(table) for table in self.probs))
        checked = [
            as_float_array(f"policy[{h}]", table, (self.layered.layers[h].size, self.layered.mdp.n_actions))
            for h, table in enumerate(self.probs)
        ]
        if not are_probability_rows(np.concatenate(checked)):
            # Rare path: find the first offending layer for the message.
            for h, array in enumerate(checked):
                check_probability_rows(f"policy[{h}]", array, f"policy[{h}][node, :]")
        object.__setattr__(self, "probs", tuple(checked))

    @property
    def horizon(self) -> int:
        return len(self.probs)

    @classmethod
    def from_logits(cls, layered: LayeredMDP, logits: Sequence[np.ndarray]) -> AugmentedPolicy:
        """π_h(a | node) = softmax(logits[h][node, :]) with ``logits[h]`` of shape ``(n_h, A)``."""
        return cls(
            layered,
            tuple(softmax(as_float_array(f"logits[{h}]", table, (None, None))) for h, table in enumerate(logits)),
        )

    @classmethod
    def from_markov(cls, layered: LayeredMDP, policy: MarkovPolicy) -> AugmentedPolicy:
        """The Markov policy seen as a cost-augmented policy that ignores C_h."""
        policy.check_compatible(layered.mdp)
        return cls(layered, tuple(policy.layer_probs(layered, h) for h in range(layered.mdp.horizon)))

    @classmethod
    def from_function(
        cls, layered: LayeredMDP, function: Callable[[int, np.ndarray, np.ndarray], np.ndarray]
    ) -> AugmentedPolicy:
        """Tabulate ``function(h, states (n,), cumulative_costs (n, N) float) -> probs (n, A)`` on the nodes.

        Needs a layered MDP built with ``collapse=False``, where every node carries its exact C_h.
        """
        if layered.collapse:
            raise ValueError(
                "layered: expected a layered MDP built with collapse=False (nodes must keep C_h), got collapse=True"
            )
        tables = []
        for h in range(layered.mdp.horizon):
            layer = layered.layers[h]
            tables.append(function(h, layer.states, layer.cumulative / layered.costs.scale))
        return cls(layered, tuple(tables))

    def to_markov(self) -> MarkovPolicy:
        """π_h(a | s) ``(H, S, A)`` of a policy whose layers have one node per reachable state (all-zero costs).

        States a layer does not reach get the uniform row (they are never visited, so nothing depends on it).
        """
        mdp = self.layered.mdp
        probs = np.full((mdp.horizon, mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
        for h in range(mdp.horizon):
            states = self.layered.layers[h].states
            if len(np.unique(states)) != len(states):
                raise ValueError(
                    f"policy: expected one node per state in layer {h} (all-zero costs), got "
                    f"{len(states)} nodes on {len(np.unique(states))} states"
                )
            probs[h, states] = self.probs[h]
        return MarkovPolicy(probs)

    def layer_probs(self, layered: LayeredMDP, h: int) -> np.ndarray:
        if layered is not self.layered:
            raise ValueError("policy: this cost-augmented policy belongs to another layered MDP")
        return self.probs[h]

    def nodes(
        self, h: int, s: int | npt.ArrayLike, C: float | Fraction | Sequence[Any] | np.ndarray
    ) -> int | np.ndarray:
        """Node indices of layer ``h`` for state(s) ``s`` and real cumulative cost(s) ``C`` (module docstring).

        Returns an int for one state, int64 ``(K,)`` for states ``(K,)`` (``C`` then ``(K,)`` for N = 1 or
        ``(K, N)``). Raises ``ValueError`` naming (h, s, C) if a pair is not reachable at step h.
        """
        h, states, scalar = _step_and_states(h, s, self.horizon, self.layered.mdp.n_states)
        costs = self.layered.costs
        integer = _integer_cumulative(C, len(states), costs.n_constraints, costs.scale, scalar)
        try:
            found = self.layered.locate(h, states, integer)
        except ValueError:
            layer = self.layered.layers[h]
            missing = [i for i in range(len(states)) if not _is_node(self.layered, h, states[i], integer[i])]
            i = missing[0]
            reached = np.unique(layer.states)
            raise ValueError(
                f"C: (h, s, C) = ({h}, {int(states[i])}, {_format_cost(integer[i], costs.scale)}) is not reachable "
                f"under any policy (layer h = {h} reaches states {reached.tolist()[:20]}"
                f"{'...' if len(reached) > 20 else ''}); C is the cumulative cost of the steps before h"
            ) from None
        return int(found[0]) if scalar else found

    def action_probabilities(
        self, h: int, s: int | npt.ArrayLike, C: float | Fraction | Sequence[Any] | np.ndarray
    ) -> np.ndarray:
        """π_h(· | s, C_h = C): shape ``(A,)`` for one state, ``(K, A)`` for states ``(K,)``.

        ``h`` is 0..H-1 (the paper's step h+1); ``C`` the real cumulative cost before step h, read exactly (module
        docstring). On a collapsed layered MDP every C whose outcome is already decided gives the same row.
        """
        found = self.nodes(h, s, C)
        return self.probs[_checked_step(h, self.horizon)][found]

    def sample(
        self, rng: np.random.Generator, h: int, s: int | npt.ArrayLike, C: float | Fraction | Sequence[Any] | np.ndarray
    ) -> int | np.ndarray:
        """Draw A_h ~ π_h(· | s, C): an int for one state, int64 ``(K,)`` for states ``(K,)``."""
        return _sample(rng, self.action_probabilities(h, s, C))

    def act(self, h: int, s: int | npt.ArrayLike, C: float | Fraction | Sequence[Any] | np.ndarray) -> int | np.ndarray:
        """The most probable action under π_h(· | s, C) (lowest index among ties): an int, or int64 ``(K,)``.

        The C-CMDP optimum is randomised in general: :meth:`sample` follows it, ``act`` does not.
        """
        return _mode(self.action_probabilities(h, s, C))

    def table(
        self,
        h: int | Iterable[int] | None = None,
        states: int | Iterable[int] | None = None,
        *,
        digits: int = 3,
        action_names: Sequence[str] | None = None,
        max_rows: int = 500,
    ) -> str:
        """π_h(a | s, C_h) as a text table, one row per node (h, s, C_h), sorted by h, s, C.

        C is printed exactly (fractions); a decided node of a collapsed layered MDP prints ``safe`` (violation
        impossible) or ``violated`` (certain) for every C it stands for. ``h`` and ``states`` restrict the rows (an
        int or ints). Raises ``ValueError`` past ``max_rows`` rows: restrict ``h``/``states`` or raise ``max_rows``.
        """
        from clhf_exact.engine.augmented import SAFE, UNDECIDED

        mdp = self.layered.mdp
        steps = _selection("h", h, self.horizon)
        chosen = set(_selection("states", states, mdp.n_states).tolist())
        scale = self.layered.costs.scale
        rows = []
        for step in steps:
            layer = self.layered.layers[step]
            keep = np.nonzero(np.isin(layer.states, list(chosen)))[0]
            order = np.lexsort((*layer.cumulative[keep].T[::-1], layer.status[keep], layer.states[keep]))
            for node in keep[order]:
                status = layer.status[node]
                label = (
                    _format_cost(layer.cumulative[node], scale)
                    if status == UNDECIDED
                    else "safe"
                    if status == SAFE
                    else "violated"
                )
                rows.append((str(step), str(int(layer.states[node])), label, self.probs[step][node]))
            if len(rows) > max_rows:
                break
        return _format_table(("h", "s", "C_h"), rows, mdp.n_actions, digits, action_names, max_rows)


def _checked_step(h, horizon: int) -> int:
    """The step h as an int in [0, H) (0-based: the paper's step h+1)."""
    if isinstance(h, (bool, np.bool_)) or not isinstance(h, (int, np.integer)) or not 0 <= h < horizon:
        raise ValueError(f"h: expected an integer step in [0, {horizon}) (0-based: the paper's step h+1), got {h!r}")
    return int(h)


def _step_and_states(h, s, horizon: int, n_states: int) -> tuple[int, np.ndarray, bool]:
    """(h, states ``(K,)`` int64, whether ``s`` was one state)."""
    h = _checked_step(h, horizon)
    states = as_index_array("s", s, n_states)
    if states.ndim > 1:
        raise ValueError(f"s: expected a state index or a 1-dimensional array of them, got shape {states.shape}")
    return h, states.reshape(-1), states.ndim == 0


#: A float C is read as k/D if |C·D − k| is at most this (a float sum of H step costs is off by ~H·1e-16·|C|).
_GRID_TOLERANCE = 1e-6


def _integer_cumulative(C, n_items: int, n_constraints: int, scale: int, scalar: bool) -> np.ndarray:
    """D·C exactly, int64 ``(K, N)``, from real cumulative costs (see the module docstring)."""
    if isinstance(C, (str, bytes)) or C is None:
        raise ValueError(
            f"C: expected the real cumulative cost(s) C_h (a number or a sequence of N = {n_constraints}), got {C!r}"
        )
    array = np.array(C, dtype=object)
    expected = (
        ((n_constraints,) if n_constraints > 1 else ())
        if scalar
        else ((n_items, n_constraints) if n_constraints > 1 else (n_items,))
    )
    if array.shape == (1,) and n_constraints == 1 and scalar:
        array = array.reshape(())
    if array.shape != expected:
        raise ValueError(
            f"C: expected shape {expected} (N = {n_constraints} constraint(s), "
            f"{'one state' if scalar else f'{n_items} states'}), got shape {array.shape}"
        )
    flat = array.reshape(-1)
    integers = np.empty(len(flat), dtype=np.int64)
    for i, value in enumerate(flat):
        integers[i] = _on_grid(value, scale)
    return integers.reshape(n_items, n_constraints)


def _on_grid(value, scale: int) -> int:
    """k = D·value exactly, for a Fraction/int on the grid k/D or a float within :data:`_GRID_TOLERANCE`/D of it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"C: expected real numbers (Fraction, int or float), got {value!r}")
    if isinstance(value, (Fraction, int, np.integer)):
        # numpy integers are registered as numbers.Integral, which the stubs of Fraction do not know.
        scaled = Fraction(cast(numbers.Rational, value)) * scale
        if scaled.denominator != 1:
            raise ValueError(
                f"C: {value} is not a multiple of 1/{scale}, the grid of these costs, so no trajectory "
                "has this cumulative cost"
            )
        return int(scaled)
    value = float(value)
    if not np.isfinite(value) or abs(value) * scale >= 2.0**52:
        raise ValueError(f"C: expected a finite float with |C|·{scale} < 2**52, got {value!r}; pass a Fraction")
    k = round(value * scale)
    if abs(value * scale - k) > _GRID_TOLERANCE:
        raise ValueError(
            f"C: {value!r} is not a multiple of 1/{scale} (the grid of these costs; nearest "
            f"{Fraction(k, scale)}), so no trajectory has this cumulative cost"
        )
    return int(k)


def _format_cost(integer_row: np.ndarray, scale: int) -> str:
    """An exact C ``(N,)`` given as D·C, printed as fractions (comma-separated for N > 1)."""
    return ", ".join(str(Fraction(int(v), scale)) for v in np.asarray(integer_row).reshape(-1))


def _is_node(layered: LayeredMDP, h: int, state: int, integer_row: np.ndarray) -> bool:
    try:
        layered.locate(h, np.array([state]), integer_row[None])
    except ValueError:
        return False
    return True


def _sample(rng: np.random.Generator, probs: np.ndarray):
    check_rng(rng)
    table = np.atleast_2d(probs)
    cumulative = np.cumsum(table, axis=1)
    cumulative[:, -1] = np.inf  # row sums are 1 only up to round-off
    draws = rng.random(len(table))
    actions = np.argmax(cumulative > draws[:, None], axis=1).astype(np.int64)
    return int(actions[0]) if probs.ndim == 1 else actions


def _mode(probs: np.ndarray):
    actions = np.argmax(probs, axis=-1)
    return int(actions) if probs.ndim == 1 else actions.astype(np.int64)


def _selection(name: str, value, size: int) -> np.ndarray:
    """All of 0..size-1 for None, else the given index or indices, checked."""
    if value is None:
        return np.arange(size)
    if isinstance(value, Iterable) and not isinstance(value, np.ndarray):
        value = list(value)
    return np.unique(as_index_array(name, value, size).reshape(-1))


def _format_table(
    keys: tuple[str, ...], rows: list, n_actions: int, digits: int, action_names: Sequence[str] | None, max_rows: int
) -> str:
    max_rows = check_positive_int("max_rows", max_rows)
    digits = check_positive_int("digits", digits, minimum=0)
    if len(rows) > max_rows:
        raise ValueError(
            f"max_rows: the table has more than {max_rows} rows ({len(rows)} so far); restrict h= or "
            "states=, or raise max_rows"
        )
    names = [f"a{a}" for a in range(n_actions)] if action_names is None else [str(n) for n in action_names]
    if len(names) != n_actions:
        raise ValueError(f"action_names: expected {n_actions} names, got {len(names)}")
    header = [*keys, *names]
    body = [[*row[:-1], *(f"{p:.{digits}f}" for p in row[-1])] for row in rows]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    lines = ["  ".join(cell.rjust(width) for cell, width in zip(line, widths)) for line in [header, *body]]
    lines.insert(1, "  ".join("-" * width for width in widths))
    return "\n".join(lines)


@overload
def as_policy(policy: _LatticePolicy, mdp: FiniteMDP) -> _LatticePolicy: ...


@overload
def as_policy(
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike, mdp: FiniteMDP
) -> MarkovPolicy | AugmentedPolicy: ...


def as_policy(
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | _OnCostLattice | npt.ArrayLike, mdp: FiniteMDP
) -> MarkovPolicy | AugmentedPolicy | _OnCostLattice:
    """Accept a policy object (Markov, softmax or cost-augmented) or an ``(H, S, A)`` array of probabilities,
    checked against ``mdp``."""
    check_mdp(mdp)
    if isinstance(policy, AugmentedPolicy):
        if policy.layered.mdp.fingerprint != mdp.fingerprint:
            raise ValueError("policy: this cost-augmented policy was built for another MDP")
        return policy
    if getattr(policy, "is_lattice_policy", False):
        # A cost-augmented policy on the dense cost lattice (clhf_exact.engine.lattice_policy.LatticePolicy).
        on_lattice = cast("_OnCostLattice", policy)
        if on_lattice.lattice.mdp.fingerprint != mdp.fingerprint:
            raise ValueError("policy: this cost-augmented policy was built for another MDP")
        return on_lattice
    if isinstance(policy, SoftmaxPolicy):
        policy = policy.to_markov()
    elif not isinstance(policy, MarkovPolicy):
        # MarkovPolicy converts (and checks) an array-like of probabilities.
        policy = MarkovPolicy(cast(np.ndarray, policy))
    policy.check_compatible(mdp)
    return policy
