"""Everything reachable from a frozen or cached object is read-only.

Each test builds one public frozen type, forces its cached properties, walks its attributes recursively (dataclass
fields, ``__dict__`` entries incl. lazily cached values, tuples, lists, dicts, scipy sparse matrices' ``data``,
``indices``, ``indptr``) and tries to write every numpy array it reaches: each write must raise
``ValueError: assignment destination is read-only``.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect

import numpy as np
import pytest
import scipy.sparse as sp

import clhf_exact as ce
from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import Trajectories, enumerate_trajectories
from clhf_exact.envs import frozen_lake, gymnasium_tables
from clhf_exact.learning.decision import TabularDecisionFunction, fit_tabular_convex
from clhf_exact.learning.feedback import LogisticFeedback, collect_iid
from clhf_exact.mdp import FiniteMDP
from clhf_exact.solvers.lagrangian import lagrangian_policy, solve_dual

DELTA = 0.6


@functools.cache
def _problem() -> tuple[FiniteMDP, Costs]:
    rng = np.random.default_rng(12)
    n_states, n_actions, horizon = 3, 2, 3
    weights = rng.integers(1, 4, size=(n_states, n_actions, n_states)).astype(float)
    mdp = FiniteMDP(
        np.full(n_states, 1 / n_states),
        weights / weights.sum(axis=-1, keepdims=True),
        rng.choice(np.arange(-4, 5) / 4, size=(n_states, n_actions, n_states)),
        horizon,
    )
    costs = Costs(rng.choice(np.arange(-4, 5) / 4, size=(2, n_states, n_actions, n_states)), [0.75, 0.5])
    return mdp, costs


def _layered():
    mdp, costs = _problem()
    return ce.layered_mdp(mdp, costs)


def _uncollapsed():
    mdp, costs = _problem()
    return ce.build_layered_mdp(mdp, costs, collapse=False)


def _feedback():
    mdp, costs = _problem()
    return collect_iid(mdp, ce.MarkovPolicy.uniform(mdp), costs, LogisticFeedback(2.0), 20, np.random.default_rng(0))


def _erm():
    data = _feedback()
    mdp, _ = _problem()
    return fit_tabular_convex(data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions)


BUILDERS = {
    "FiniteMDP": lambda: _problem()[0],
    "Costs": lambda: _problem()[1],
    "MarkovPolicy": lambda: ce.MarkovPolicy.from_logits(np.random.default_rng(1).normal(size=(3, 3, 2))),
    "MarkovPolicy.deterministic": lambda: ce.MarkovPolicy.deterministic(np.zeros((3, 3), dtype=int), 2),
    "AugmentedPolicy": lambda: ce.AugmentedPolicy.from_markov(_layered(), ce.MarkovPolicy.uniform(_problem()[0])),
    "LayeredMDP": _layered,
    "LayeredMDP(collapse=False)": _uncollapsed,
    "CostDistribution": lambda: ce.cumulative_cost_distribution(
        _problem()[0], ce.MarkovPolicy.uniform(_problem()[0]), _problem()[1]
    ),
    "Trajectories": lambda: enumerate_trajectories(_problem()[0]),
    "ConstrainedResult(C-CMDP, DUAL)": lambda: ce.solve_chance_constrained(*_problem(), DELTA, solver="DUAL"),
    "ConstrainedResult(C-CMDP, CLARABEL)": lambda: ce.solve_chance_constrained(*_problem(), DELTA, solver="CLARABEL"),
    "ConstrainedResult(E-CMDP)": lambda: ce.solve_expected_constrained(
        _problem()[0], Costs(np.minimum(_problem()[1].values, 0))
    ),
    "ConstrainedResult(unconstrained)": lambda: ce.solve_unconstrained(*_problem()),
    "MarkovChanceResult": lambda: ce.best_markov_policy(*_problem(), DELTA, restarts=1),
    "DualSolution": lambda: solve_dual(_layered(), DELTA),
    "GreedyPolicy": lambda: lagrangian_policy(_layered(), 0.5),
    "FeedbackDataset": _feedback,
    "TabularDecisionFunction": lambda: TabularDecisionFunction.from_costs(_problem()[1], 3),
    "ERMResult": _erm,
    "FrozenLakeInstance": lambda: frozen_lake(horizon=4),
    "CCPGResult": lambda: ce.ccpg_exact(*_problem(), DELTA, iterations=3, learning_rate=0.5, dual_learning_rate=1.0),
    "ToyTextTables": lambda: gymnasium_tables(pytest.importorskip("gymnasium").make("FrozenLake-v1")),
    "CostLattice (after its passes)": lambda: _used_lattice(),
}


def _used_lattice():
    """A cached lattice after a gradient, a dual path and a probability: its per-layer plans, sums, blocks and kept
    pass are filled in."""
    from clhf_exact.engine import lattice as lt
    from clhf_exact.envs import lake
    from clhf_exact.solvers.lattice_dual import solve_dual as lattice_solve_dual

    instance = lake(6, constraints="two_holes", horizon=8)
    lattice = lt.cost_lattice(instance.mdp, instance.costs)
    probs = ce.softmax(np.random.default_rng(2).normal(size=(8, 36, 5)))
    lt.violation_gradient(lattice, probs, True)
    lattice_solve_dual(lattice, 0.1)
    lt.violation_probability(lattice, probs)
    return lattice


def _force_cached(obj) -> None:
    """Evaluate every property, so that lazily cached values land in ``__dict__`` and are walked."""
    for name, attribute in inspect.getmembers(type(obj)):
        if isinstance(attribute, (property, functools.cached_property)):
            try:
                getattr(obj, name)
            except Exception:  # a property that does not apply to this instance caches nothing
                pass


def _reachable_arrays(obj, path: str, seen: set, found: list) -> None:
    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        found.append((path, obj))
        if obj.dtype == object:
            for index, element in np.ndenumerate(obj):
                _reachable_arrays(element, f"{path}[{index}]", seen, found)
        return
    if sp.issparse(obj):
        for name in ("data", "indices", "indptr"):
            if hasattr(obj, name):
                _reachable_arrays(getattr(obj, name), f"{path}.{name}", seen, found)
        return
    if isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            _reachable_arrays(item, f"{path}[{i}]", seen, found)
        return
    if isinstance(obj, dict):
        for key, item in obj.items():
            _reachable_arrays(item, f"{path}[{key!r}]", seen, found)
        return
    if not type(obj).__module__.startswith("clhf_exact"):
        return
    _force_cached(obj)
    attributes = dict(getattr(obj, "__dict__", {}))
    if dataclasses.is_dataclass(obj):
        attributes.update({field.name: getattr(obj, field.name) for field in dataclasses.fields(obj)})
    for name, item in attributes.items():
        _reachable_arrays(item, f"{path}.{name}", seen, found)


def _writable(array: np.ndarray) -> bool:
    if array.size == 0:
        return bool(array.flags.writeable)
    first = (0,) * array.ndim
    try:
        array[first] = array[first]
    except ValueError as error:
        assert "assignment destination is read-only" in str(error)
        return False
    return True


@pytest.mark.parametrize("name", list(BUILDERS))
def test_every_reachable_array_is_read_only(name):
    found: list = []
    _reachable_arrays(BUILDERS[name](), name, set(), found)
    assert found, f"{name}: the walk reached no array"
    writable = [path for path, array in found if _writable(array)]
    assert not writable, f"{name}: writable arrays {writable}"


def test_the_walk_reaches_csr_parts_and_cached_properties():
    # The walk itself must see what the rule is about: the CSR parts of the (lazily) transposed layers and the cached
    # arrays of FiniteMDP; otherwise the test above could pass by looking at nothing.
    found: list = []
    _reachable_arrays(_layered(), "layered", set(), found)
    paths = {path for path, _ in found}
    assert {
        "layered.transitions[0].data",
        "layered.transitions[0].indptr",
        "layered._transposed[0].indices",
        "layered.mdp.expected_reward",
        "layered.mdp.valid",
    } <= paths


def test_a_writable_array_is_caught():
    # The walker flags a writable array hidden in a tuple in a frozen object's __dict__.
    policy = ce.MarkovPolicy.uniform(_problem()[0])
    object.__setattr__(policy, "_hidden", (np.zeros(2),))
    found: list = []
    _reachable_arrays(policy, "policy", set(), found)
    assert [path for path, array in found if _writable(array)] == ["policy._hidden[0]"]


def test_inputs_are_copied():
    # Read-only storage must not alias the caller's arrays, which stay writable.
    states, actions = np.array([[0, 1, 2, 0]]), np.array([[1, 0, 1]])
    trajectories = Trajectories(states, actions)
    states[0, 0] = 2
    assert trajectories.states[0, 0] == 0 and states.flags.writeable
    values = np.zeros((1, 3, 2, 3))
    costs = Costs(values)
    values[0, 0, 0, 0] = 1.0
    assert costs.values[0, 0, 0, 0] == 0.0 and costs.integer_values[0, 0, 0, 0] == 0


def test_only_the_arrays_a_builder_hands_over_are_kept_uncopied():
    from clhf_exact._validation import adopting

    transition = np.full((2, 1, 2), 0.5)
    mine, handed = np.zeros((2, 1, 2)), np.zeros((2, 1, 2))
    with adopting(transition, handed):
        mdp = FiniteMDP(np.array([1.0, 0.0]), transition, mine, 3)
    assert mdp.transition is transition and not transition.flags.writeable  # kept, and read-only from now on
    assert mdp.reward is not mine and mine.flags.writeable  # not handed over: copied, the caller's stays writable
    copied = FiniteMDP(np.array([1.0, 0.0]), np.full((2, 1, 2), 0.5), handed, 3)
    assert copied.reward is not handed and handed.flags.writeable  # the block has ended


def test_mutating_a_cache_cannot_change_another_mdps_answer():
    # The case: layered_mdp(m, c).transposed[-1].data[:] = 0 changed violation_probability of a different but
    # equal MDP (the cache is keyed by content). Every route to those arrays now refuses the write.
    mdp, costs = _problem()
    policy = ce.MarkovPolicy.uniform(mdp)
    before = ce.violation_probability(mdp, policy, costs)
    layered = ce.layered_mdp(mdp, costs)
    for array in (layered.transposed[-1].data, layered.transitions[-1].data, mdp.expected_reward, mdp.valid):
        with pytest.raises(ValueError, match="assignment destination is read-only"):
            array[...] = 0
    twin = FiniteMDP(np.array(mdp.initial), np.array(mdp.transition), np.array(mdp.reward), mdp.horizon)
    assert ce.violation_probability(twin, policy, costs) == before
