"""The memory budget bounds the process — the default respects RLIMIT_AS and the cgroup, every
public exact function takes ``memory_budget=``, and oversized lakes and policies refuse in seconds."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from _refusal import run_refusal

import clhf_exact as ce
from clhf_exact import budget
from clhf_exact.envs import frozen_lake, lake

pytestmark = pytest.mark.integration

#: The address-space limit of the child processes: above the imports (~170 MiB mapped), far below the cases.
_ADDRESS_LIMIT = 3 * 2**30
_PRELUDE = """
import resource, time
resource.setrlimit(resource.RLIMIT_AS, ({limit}, {limit}))
import numpy as np
import clhf_exact as ce
rng = np.random.default_rng(0)
"""
_CASES = {
    # Died of MemoryError after 34 s under RLIMIT_AS 3 GiB with the old default budget.
    "gradient S=4 H=200 N=2": """
        S, A, H = 4, 2, 200
        costs = ce.Costs(np.stack([rng.integers(-10, 11, size=(S, A, S)) / 97,
                                   rng.integers(-10, 11, size=(S, A, S)) / 89]))
        mdp = ce.FiniteMDP(np.full(S, 1 / S), np.full((S, A, S), 1 / S), np.zeros((S, A, S)), H)
        run = lambda: ce.violation_probability_gradient(mdp, np.zeros((H, S, A)), costs)
    """,
    # Died of MemoryError at once.
    "envs.lake(100)": """
        run = lambda: ce.envs.lake(100)
    """,
    "MarkovPolicy.uniform H=1e8": """
        mdp = ce.FiniteMDP(np.full(4, 1 / 4), np.full((4, 2, 4), 1 / 4), np.zeros((4, 2, 4)), 10**8)
        run = lambda: ce.MarkovPolicy.uniform(mdp)
    """,
}
_RUN = """
start = time.perf_counter()
try:
    run()
except ValueError as error:
    print(f"REFUSED {time.perf_counter() - start:.3f} {error}")
except MemoryError:
    print("MEMORYERROR")
else:
    print("FINISHED")
"""


@pytest.mark.parametrize("case", sorted(_CASES))
def test_default_budget_refuses_within_seconds_under_rlimit_as(case):
    script = _PRELUDE.format(limit=_ADDRESS_LIMIT) + textwrap.dedent(_CASES[case]) + _RUN
    seconds, message, elapsed = run_refusal(script)
    assert seconds < 10 and elapsed < 60
    assert message.startswith("memory_budget: ")
    # The default budget came from the address-space limit, and the message says that raising it is the fix.
    assert "RLIMIT_AS" in message


def test_default_budget_is_capped_by_rlimit_as_in_a_child():
    script = _PRELUDE.format(limit=_ADDRESS_LIMIT) + textwrap.dedent("""
        from clhf_exact import budget
        size, source = budget.budget_source()
        room = budget.address_space_room()
        print(size, source, room)
        size, source = budget.budget_source("100GB")
        print(size, source)
    """)
    finished = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert finished.returncode == 0, finished.stderr[-2000:]
    first, second = finished.stdout.splitlines()
    size, source, room = first.split(" ", 1)[0], first.split(" ", 1)[1].rsplit(" ", 1)[0], first.rsplit(" ", 1)[1]
    assert source == "the address-space limit RLIMIT_AS"
    assert int(size) <= budget.HARD_LIMIT_FRACTION * int(room) + 1
    assert 0 < int(room) < _ADDRESS_LIMIT
    # An explicit budget above the limit is capped too: past RLIMIT_AS an allocation fails whatever it says.
    assert second.endswith("the address-space limit RLIMIT_AS") and int(second.split()[0]) == int(size)


def test_budget_without_hard_limits_is_half_the_available_memory(monkeypatch):
    monkeypatch.setattr(budget, "address_space_room", lambda: None)
    monkeypatch.setattr(budget, "cgroup_room", lambda: None)
    monkeypatch.setattr(budget, "available_memory", lambda: 8 * 2**30)
    monkeypatch.delenv(budget.ENV_VAR, raising=False)
    assert budget.budget_source() == (4 * 2**30, "half the available memory")
    monkeypatch.setattr(budget, "cgroup_room", lambda: 2**30)
    assert budget.budget_source() == (int(budget.HARD_LIMIT_FRACTION * 2**30), "the cgroup's memory.max")
    assert budget.budget_source("100MB") == (10**8, "memory_budget=")
    with pytest.raises(ValueError, match=r"or raise the cgroup's memory.max \(the budget is capped by it\)"):
        budget.check_within_budget("x", 2**31, budget.memory_budget(), advice="do less")


def test_cgroup_room_reads_v2_files(tmp_path, monkeypatch):
    (tmp_path / "memory.max").write_text("1073741824\n")
    (tmp_path / "memory.current").write_text("536870912\n")
    (tmp_path / "memory.stat").write_text("anon 1\ninactive_file 268435456\n")
    monkeypatch.setattr(budget, "_cgroup_directory", lambda: (str(tmp_path), "v2"))
    assert budget.cgroup_room() == 2**30 - (2**29 - 2**28)
    (tmp_path / "memory.max").write_text("max\n")
    assert budget.cgroup_room() is None


def _small():
    instance = frozen_lake(safe_cost=-0.01, horizon=8)
    return instance.mdp, instance.costs, ce.MarkovPolicy.uniform(instance.mdp)


_PUBLIC = {
    "violation_probability": lambda mdp, costs, policy, b: ce.violation_probability(
        mdp, policy, costs, memory_budget=b
    ),
    "expected_return": lambda mdp, costs, policy, b: ce.expected_return(mdp, policy, memory_budget=b),
    "expected_costs": lambda mdp, costs, policy, b: ce.expected_costs(mdp, policy, costs, memory_budget=b),
    "occupancy_measure": lambda mdp, costs, policy, b: ce.occupancy_measure(mdp, policy, memory_budget=b),
    "state_distribution": lambda mdp, costs, policy, b: ce.state_distribution(mdp, policy, memory_budget=b),
    "cumulative_cost_distribution": lambda mdp, costs, policy, b: (
        ce.cumulative_cost_distribution(mdp, policy, costs, memory_budget=b).probabilities
    ),
    "violation_probability_gradient": lambda mdp, costs, policy, b: ce.violation_probability_gradient(
        mdp, np.log(policy.probs), costs, memory_budget=b
    ),
    "expected_return_gradient": lambda mdp, costs, policy, b: ce.expected_return_gradient(
        mdp, np.log(policy.probs), memory_budget=b
    ),
    "min_violation_probability": lambda mdp, costs, policy, b: ce.min_violation_probability(
        mdp, costs, memory_budget=b
    ),
    "solve_chance_constrained": lambda mdp, costs, policy, b: (
        ce.solve_chance_constrained(mdp, costs, 0.5, memory_budget=b).value
    ),
    "MarkovPolicy.uniform": lambda mdp, costs, policy, b: ce.MarkovPolicy.uniform(mdp, memory_budget=b).probs,
    "lake": lambda mdp, costs, policy, b: lake(5, memory_budget=b).mdp.n_states,
}


@pytest.mark.parametrize("name", sorted(_PUBLIC))
def test_every_public_exact_function_takes_memory_budget(name):
    mdp, costs, policy = _small()
    function = _PUBLIC[name]
    generous = function(mdp, costs, policy, "1GB")
    np.testing.assert_array_equal(
        np.asarray(generous, dtype=float), np.asarray(function(mdp, costs, policy, None), dtype=float)
    )
    with pytest.raises(ValueError, match=r"memory_budget: .* more than the memory budget of 16 B"):
        function(mdp, costs, policy, 16)


def test_lake_refuses_past_the_budget_before_allocating():
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"memory_budget: the 70x70 lake \('two_holes': N = 2.*use a smaller size L"):
        lake(70, constraints="two_holes", memory_budget="1GB")
    assert time.perf_counter() - start < 1.0
    assert lake(6, memory_budget="1GB").n_states == 36


def test_peak_rss_counts_the_process_own_memory_not_its_parents():
    # The parent holds 400 MB (touched) when it starts the child: a child's ru_maxrss on Linux starts at that peak,
    # its peak_rss must not.
    held = np.ones(50_000_000)
    code = "from clhf_exact.budget import peak_rss; import numpy as np; a = peak_rss(); b = np.ones(25_000_000); print(a, peak_rss())"
    before, after = map(
        int, subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    )
    del held
    assert 10 * 2**20 < before < 300 * 2**20
    assert after - before > 150 * 2**20  # the child's own 200 MB array
