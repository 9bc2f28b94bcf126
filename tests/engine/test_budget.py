"""The layered structure: read-only caches, validated policies, the memory budget."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
import scipy.sparse as sp
from _refusal import run_refusal

import clhf_exact as ce
from clhf_exact.engine.augmented import build_layered_mdp, layered_mdp
from clhf_exact.envs import frozen_lake


def _arrays_reachable(layered):
    """Every array a user can reach from a built LayeredMDP (after its caches are filled)."""
    layered.transposed, layered._lookup  # noqa: B018 - fill the caches
    yield "initial", layered.initial
    yield "violated", layered.violated
    for h, layer in enumerate(layered.layers):
        yield f"layers[{h}].states", layer.states
        yield f"layers[{h}].cumulative", layer.cumulative
        yield f"layers[{h}].status", layer.status
    for name, matrices in (("transitions", layered.transitions), ("transposed", layered.transposed)):
        for h, matrix in enumerate(matrices):
            assert isinstance(matrix, sp.csr_matrix)
            for part in ("data", "indices", "indptr"):
                yield f"{name}[{h}].{part}", getattr(matrix, part)
    for h, (keys, order) in enumerate(layered._lookup):
        yield f"_lookup[{h}].sorted_keys", keys
        yield f"_lookup[{h}].order", order
    for h in range(layered.horizon):
        yield f"expected_reward({h})", layered.expected_reward(h)


def test_every_array_of_a_layered_mdp_is_read_only():
    lake = frozen_lake(horizon=6)
    layered = build_layered_mdp(lake.mdp, lake.costs)
    names = []
    for name, array in _arrays_reachable(layered):
        names.append(name)
        with pytest.raises(ValueError, match="read-only"):
            array.reshape(-1)[:1] = 0
    assert len(names) > 10 * lake.mdp.horizon


def test_writing_the_cached_transposed_cannot_change_another_equal_mdp():
    """The cache is keyed by content, so a write would leak into an equal, different MDP."""
    lake = frozen_lake(safe_cost=-0.01, horizon=20)
    policy = ce.MarkovPolicy.uniform(lake.mdp)
    before = ce.violation_probability(lake.mdp, policy, lake.costs)
    assert 0.0 < before < 1.0
    cached = layered_mdp(lake.mdp, lake.costs)
    for matrix in (cached.transposed[-1], cached.transitions[-1]):
        for part in ("data", "indices", "indptr"):
            with pytest.raises(ValueError, match="read-only"):
                getattr(matrix, part)[:] = 0
    equal = frozen_lake(safe_cost=-0.01, horizon=20)
    assert equal.mdp is not lake.mdp
    assert ce.violation_probability(equal.mdp, ce.MarkovPolicy.uniform(equal.mdp), equal.costs) == before


def test_cost_distribution_is_read_only():
    lake = frozen_lake(horizon=5)
    distribution = ce.cumulative_cost_distribution(lake.mdp, ce.MarkovPolicy.uniform(lake.mdp), lake.costs)
    for name in ("values", "numerators", "probabilities", "violates"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(distribution, name)[:1] = 0


@pytest.mark.parametrize("function", [ce.node_distribution, ce.violation_values, ce.return_values])
@pytest.mark.parametrize(
    ("shape", "found"), [((5, 25, 5), r"\(5, 25, 5\)"), ((3, 25, 5), r"\(3, 25, 5\)"), ((4, 30, 5), r"\(4, 30, 5\)")]
)
def test_layered_functions_refuse_a_markov_policy_of_the_wrong_shape(function, shape, found):
    lake = frozen_lake(horizon=4)
    layered = layered_mdp(lake.mdp, lake.costs)
    policy = ce.MarkovPolicy(np.full(shape, 1 / shape[2]))
    with pytest.raises(
        ValueError, match=rf"policy: expected shape \(H, S, A\) = \(4, 25, 5\) for this MDP, got {found}"
    ):
        function(layered, policy)
    with pytest.raises(ValueError, match=r"policy: expected shape \(H, S, A\) = \(4, 25, 5\)"):
        ce.AugmentedPolicy.from_markov(layered, policy)


def test_layered_functions_refuse_a_policy_of_another_layered_mdp():
    lake = frozen_lake(horizon=4)
    layered = build_layered_mdp(lake.mdp, lake.costs)
    other = build_layered_mdp(lake.mdp, lake.costs)
    policy = ce.AugmentedPolicy.from_markov(other, ce.MarkovPolicy.uniform(lake.mdp))
    for function in (ce.node_distribution, ce.violation_values, ce.return_values):
        with pytest.raises(ValueError, match="policy: expected a cost-augmented policy on this layered MDP"):
            function(layered, policy)
    with pytest.raises(TypeError, match="policy: expected a MarkovPolicy, an \\(H, S, A\\) array"):
        ce.node_distribution(layered, "uniform")


def test_augmented_gradients_validate_their_logits():
    lake = frozen_lake(horizon=3)
    layered = layered_mdp(lake.mdp, lake.costs)
    good = [np.zeros((n, 5)) for n in layered.layer_sizes[:-1]]
    nan = [table.copy() for table in good]
    nan[1][0, 2] = np.nan
    functions = (
        ce.augmented_violation_probability_gradient,
        ce.augmented_violation_probability_gradient_autograd,
        ce.augmented_expected_return_gradient,
    )
    for function in functions:
        with pytest.raises(ValueError, match=r"logits\[1\]: expected finite values, got nan at index \(0, 2\)"):
            function(layered, nan)
        with pytest.raises(ValueError, match=r"logits: expected 3 layers \(h = 0..H-1\), got 2"):
            function(layered, good[:2])
        wrong = list(good)
        wrong[2] = np.zeros((layered.layer_sizes[2] + 1, 5))
        with pytest.raises(
            ValueError,
            match=rf"logits\[2\]: expected shape \({layered.layer_sizes[2]}, 5\), "
            rf"got \({layered.layer_sizes[2] + 1}, 5\)",
        ):
            function(layered, wrong)
    np.testing.assert_allclose(functions[0](layered, good)[0], functions[1](layered, good)[0], atol=1e-14)


# Each case refuses with a ValueError in seconds, in a process whose address space is capped above
# the imports but far below what the build would take; the budget passed is below that cap.
_ADDRESS_LIMIT = 1536 * 2**20
_BUDGET = "600MiB"
_CASES = {
    "two_rational_tables": """
        S, A, H = 4, 2, 200
        costs = ce.Costs(np.stack([rng.integers(-10, 11, size=(S, A, S)) / 97, rng.integers(-10, 11, size=(S, A, S)) / 89]))
    """,
    "many_distinct_costs": """
        S, A, H = 16, 4, 10
        costs = ce.Costs(rng.integers(-999983, 999984, size=(1, S, A, S)) / 999983)
    """,
    "huge_horizon": """
        S, A, H = 4, 2, 10**12
        costs = ce.Costs(rng.integers(-10, 11, size=(1, S, A, S)) / 10)
    """,
}
_SCRIPT = """
import resource, time
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
import numpy as np
import clhf_exact as ce
rng = np.random.default_rng(0)
{case}
mdp = ce.FiniteMDP(np.full(S, 1 / S), np.full((S, A, S), 1 / S), np.zeros((S, A, S)), H)
start = time.perf_counter()
try:
    ce.layered_mdp(mdp, costs, memory_budget={budget!r})
except ValueError as error:
    print(f"REFUSED {{time.perf_counter() - start:.3f}} {{error}}")
else:
    print("BUILT")
"""


@pytest.mark.integration
@pytest.mark.parametrize("case", sorted(_CASES))
def test_hopeless_builds_refuse_within_seconds_under_an_address_space_limit(case):
    script = _SCRIPT.format(limit=_ADDRESS_LIMIT, case=textwrap.dedent(_CASES[case]), budget=_BUDGET)
    seconds, message, elapsed = run_refusal(script)
    assert seconds < 30 and elapsed < 60
    assert message.startswith("memory_budget: ")
    assert "600.00 MiB" in message and "estimate" in message and "memory_budget=..." in message


def test_build_refuses_before_allocating_a_layer_beyond_the_budget():
    lake = frozen_lake(safe_cost=-0.01, horizon=20)
    with pytest.raises(ValueError, match=r"memory_budget: .* more than the memory budget of 1\.00 KiB"):
        build_layered_mdp(lake.mdp, lake.costs, memory_budget=1024)
    with pytest.raises(ValueError, match="memory_budget: expected a positive size"):
        build_layered_mdp(lake.mdp, lake.costs, memory_budget=0)
    # The default budget and a generous explicit one build the same structure.
    assert (
        build_layered_mdp(lake.mdp, lake.costs, memory_budget="1GB").layer_sizes
        == build_layered_mdp(lake.mdp, lake.costs).layer_sizes
    )
