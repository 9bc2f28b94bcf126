"""Reading a policy, Gymnasium both ways, ccpg_exact's defaults, dependencies, check --strict / --version."""

from __future__ import annotations

import subprocess
import sys
from fractions import Fraction

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.envs import frozen_lake, frozen_lake_variant, gymnasium_mdp, lake
from clhf_exact.testing import random_costs, random_mdp

gymnasium = pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def binding_optimum(binding_lake_optimum):
    return binding_lake_optimum


# action_probabilities, sample, act, table -----------------------------------------------------------------------


def test_action_probabilities_with_real_cumulative_cost_match_the_node_table(binding_optimum):
    instance, best = binding_optimum
    policy, layered = best.policy, best.policy.layered
    scale = instance.costs.scale
    rng = np.random.default_rng(0)
    for h in (0, 1, 7, 30, instance.mdp.horizon - 1):
        layer = layered.layers[h]
        for node in rng.choice(layer.size, size=min(5, layer.size), replace=False):
            s, integer = int(layer.states[node]), int(layer.cumulative[node, 0])
            if layer.status[node] != 0:
                continue  # decided nodes forget C
            exact = Fraction(integer, scale)
            expected = policy.probs[h][node]
            np.testing.assert_array_equal(policy.action_probabilities(h, s, exact), expected)
            np.testing.assert_array_equal(policy.action_probabilities(h, s, float(exact)), expected)
            np.testing.assert_array_equal(policy.action_probabilities(h, s, [exact]), expected)


def test_float_sums_of_step_costs_are_read_on_the_grid():
    instance = frozen_lake_variant("binding")
    best = ce.solve_chance_constrained(instance.mdp, instance.costs, instance.delta)
    # Two safe steps (-0.02 each): -0.04 as a float sum carries round-off, which the grid k/D absorbs.
    c = -0.02 + -0.02
    from_float = best.policy.action_probabilities(2, 0, c)
    np.testing.assert_array_equal(from_float, best.policy.action_probabilities(2, 0, Fraction(-4, 100)))


def test_vectorised_states_and_costs(binding_optimum):
    _, best = binding_optimum
    rows = best.policy.action_probabilities(1, np.array([0, 1, 5]), [-0.02, -0.02, -0.02])
    assert rows.shape == (3, 5)
    for row, state in zip(rows, (0, 1, 5)):
        np.testing.assert_array_equal(row, best.policy.action_probabilities(1, state, -0.02))


def test_bad_step_state_or_cost_raise_naming_the_argument(binding_optimum):
    _, best = binding_optimum
    policy = best.policy
    with pytest.raises(ValueError, match=r"h: expected an integer step in \[0, 50\)"):
        policy.action_probabilities(50, 0, 0)
    with pytest.raises(ValueError, match="h: expected"):
        policy.action_probabilities(True, 0, 0)
    with pytest.raises(ValueError, match=r"s: expected indices in \[0, 25\)"):
        policy.action_probabilities(0, 25, 0)
    with pytest.raises(ValueError, match="C: 0.013 is not a multiple of 1/50"):
        policy.action_probabilities(1, 1, 0.013)
    with pytest.raises(ValueError, match="C: 1/7 is not a multiple of 1/50"):
        policy.action_probabilities(1, 1, Fraction(1, 7))
    with pytest.raises(ValueError, match=r"C: \(h, s, C\) = \(1, 12, 1/5\) is not reachable"):
        policy.action_probabilities(1, 12, 0.2)
    with pytest.raises(ValueError, match=r"C: expected shape \(\)"):
        policy.action_probabilities(1, 1, [0.1, 0.2])
    with pytest.raises(ValueError, match="C: expected the real cumulative"):
        policy.action_probabilities(1, 1, "0.1")


def test_two_constraints_take_a_sequence_of_costs():
    rng = np.random.default_rng(3)
    mdp = random_mdp(rng, 3, 2, 3)
    costs = random_costs(rng, mdp, 2)
    layered = ce.build_layered_mdp(mdp, costs, collapse=False)
    policy = ce.AugmentedPolicy.from_logits(layered, [rng.normal(size=(n, 2)) for n in layered.layer_sizes[:-1]])
    layer = layered.layers[2]
    for node in range(layer.size):
        c = [Fraction(int(v), costs.scale) for v in layer.cumulative[node]]
        np.testing.assert_array_equal(policy.action_probabilities(2, int(layer.states[node]), c), policy.probs[2][node])
    with pytest.raises(ValueError, match=r"C: expected shape \(2,\)"):
        policy.action_probabilities(2, int(layer.states[0]), 0.0)


def test_markov_policy_ignores_cost_and_samples_with_the_right_frequencies():
    probs = np.zeros((2, 2, 3))
    probs[:, :, 0], probs[:, :, 2] = 0.25, 0.75
    policy = ce.MarkovPolicy(probs)
    np.testing.assert_array_equal(policy.action_probabilities(1, 0, C=Fraction(7, 3)), probs[1, 0])
    draws = policy.sample(np.random.default_rng(1), 0, np.zeros(20_000, dtype=int))
    assert set(np.unique(draws)) == {0, 2}
    assert abs(np.mean(draws == 2) - 0.75) < 0.02
    assert policy.act(0, 1) == 2
    assert isinstance(policy.sample(np.random.default_rng(1), 0, 1), int)
    with pytest.raises(TypeError, match="rng: expected a numpy.random.Generator"):
        policy.sample(0, 0, 0)


def test_augmented_sample_and_act_follow_the_row(binding_optimum):
    _, best = binding_optimum
    row = best.policy.action_probabilities(0, 0, 0)
    draws = best.policy.sample(np.random.default_rng(2), 0, np.zeros(10_000, dtype=int), np.zeros(10_000))
    assert set(np.unique(draws)) <= set(np.flatnonzero(row))
    np.testing.assert_allclose(np.bincount(draws, minlength=5) / 10_000, row, atol=0.02)
    assert best.policy.act(0, 0, 0) == int(np.argmax(row))


def test_tables_print_exact_costs_and_refuse_huge_ones(binding_optimum):
    instance, best = binding_optimum
    text = best.policy.table(h=[0, 1], states=[0, 1], action_names=instance.action_names)
    lines = text.splitlines()
    assert lines[0].split() == ["h", "s", "C_h", "UP", "DOWN", "LEFT", "RIGHT", "STAY"]
    assert "-1/50" in text
    assert len(lines) == 2 + 1 + 2  # header, rule, h = 0 (state 0), h = 1 (states 0, 1)
    with pytest.raises(ValueError, match="max_rows: the table has more than 10 rows"):
        best.policy.table(max_rows=10)
    markov = ce.MarkovPolicy.uniform(instance.mdp).table(h=3, states=[4])
    assert markov.splitlines()[2].split() == ["3", "4", "0.200", "0.200", "0.200", "0.200", "0.200"]
    with pytest.raises(ValueError, match=r"max_rows: the table has 1250 rows"):
        ce.MarkovPolicy.uniform(instance.mdp).table()


def test_collapsed_decided_nodes_print_their_outcome():
    instance = frozen_lake()
    best = ce.solve_chance_constrained(instance.mdp, instance.costs, instance.delta)
    assert "safe" in best.policy.table(h=instance.mdp.horizon - 1, max_rows=1000)


# Gymnasium indexing -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def taxi():
    env_id = "Taxi-v3" if "Taxi-v3" in gymnasium.registry else "Taxi-v4"
    return gymnasium_mdp(gymnasium.make(env_id))


def test_gymnasium_mdp_is_from_gymnasium_with_its_mapping(taxi):
    env_id = "Taxi-v3" if "Taxi-v3" in gymnasium.registry else "Taxi-v4"
    plain = ce.FiniteMDP.from_gymnasium(gymnasium.make(env_id))
    assert plain.fingerprint == taxi.mdp.fingerprint
    assert taxi.n_gym_states == 500 and taxi.mdp.n_states == 504
    assert taxi.gym_state.shape == (504,)
    np.testing.assert_array_equal(taxi.gym_state[:500], np.arange(500))


def test_costs_in_gymnasium_indexing_fail_with_a_hint_and_lift(taxi):
    gym_costs = np.zeros((500, 6, 500))
    gym_costs[:, 4:, :] = 0.5  # pick-up and drop-off
    policy = ce.MarkovPolicy.uniform(taxi.mdp)
    with pytest.raises(ValueError, match="gymnasium_mdp\\(env\\).lift_costs"):
        ce.violation_probability(taxi.mdp, policy, gym_costs)
    lifted = taxi.lift_costs(gym_costs, [2])
    assert lifted.shape == (1, 504, 6, 504)
    helper = taxi.costs([taxi.taking([4, 5], 0.5)], [2])
    np.testing.assert_array_equal(lifted.integer_values, helper.integer_values)
    # Steps out of the absorbing states come after the episode: they cost nothing.
    assert not np.any(lifted.values[0][taxi.tables.absorbing])
    assert 0 < ce.violation_probability(taxi.mdp, policy, lifted) < 1


def test_entering_and_reward_helpers_on_frozen_lake():
    env = gymnasium.make("FrozenLake-v1", is_slippery=False)
    gym_lake = gymnasium_mdp(env, horizon=6)
    holes = [5, 7, 11, 12]
    entering = gym_lake.entering(holes)
    mdp = gym_lake.mdp
    # Every valid step into a hole (its absorbing copy or in place) costs 1, nothing else does.
    inside = ~gym_lake.tables.absorbing[:, None, None]
    into_holes = np.isin(gym_lake.gym_state, holes)[None, None, :] & mdp.valid & inside
    np.testing.assert_array_equal((entering != 0) & mdp.valid, into_holes)
    # Reaching a hole within the horizon is the violation, computed exactly and checked against enumeration.
    costs = gym_lake.costs([entering])
    policy = ce.MarkovPolicy.uniform(mdp)
    exact = ce.violation_probability(mdp, policy, costs)
    from clhf_exact.engine.trajectories import violation_probability_by_enumeration

    assert 0 < exact < 1
    assert exact == pytest.approx(violation_probability_by_enumeration(mdp, policy, costs), abs=1e-12)
    cliff = gymnasium_mdp(
        gymnasium.make("CliffWalking-v1" if "CliffWalking-v1" in gymnasium.registry else "CliffWalking-v0"), horizon=4
    )
    cliff_cost = cliff.reward_below(-1)
    assert cliff_cost.max() == 1 and np.all(cliff.mdp.reward[cliff_cost == 1] < -1)
    with pytest.raises(ValueError, match=r"tables\[0\]: expected the MDP's shape"):
        gym_lake.costs([np.zeros((15, 4, 15))])
    with pytest.raises(ValueError, match="values: expected Gymnasium-indexed costs"):
        gym_lake.lift(np.zeros((3, 4, 3)))


# ccpg_exact's defaults ----------------------------------------------------------------------------------------


def test_ccpg_exact_defaults_reach_the_optimum_on_the_binding_lake():
    instance = frozen_lake_variant("binding")
    result = ce.ccpg_exact(instance.mdp, instance.costs, instance.delta)
    assert result.status == "feasible" and result.iterations == 300
    assert result.violation_probability <= instance.delta + 1e-12
    assert 0 <= result.relative_gap < 1e-4


@pytest.mark.slow
def test_ccpg_exact_defaults_reach_the_optimum_on_the_paper_lake_and_two_holes():
    for instance in (frozen_lake(), lake(6, constraints="two_holes")):
        result = ce.ccpg_exact(instance.mdp, instance.costs, instance.delta)
        assert result.status == "feasible" and result.relative_gap < 2e-4


# The package's lakes as Gymnasium environments, agents as policies ---------------------------------------------


def test_registered_lakes_read_back_to_the_same_mdp():
    import clhf_exact.envs.gym_register as registered

    for env_id, options, instance in (
        (registered.FROZEN_LAKE_ID, {}, frozen_lake()),
        (registered.FROZEN_LAKE_ID, {"variant": "binding"}, frozen_lake_variant("binding")),
        (
            registered.LAKE_ID,
            {"size": 7, "constraints": "two_holes", "horizon": 30},
            lake(7, constraints="two_holes", horizon=30),
        ),
    ):
        env = gymnasium.make(env_id, **options)
        back = ce.FiniteMDP.from_gymnasium(env)
        mdp = instance.mdp
        assert (back.n_states, back.n_actions, back.horizon) == (mdp.n_states, mdp.n_actions, mdp.horizon)
        np.testing.assert_array_equal(back.transition, mdp.transition)
        np.testing.assert_array_equal(back.initial, mdp.initial)
        np.testing.assert_array_equal(back.reward[mdp.valid], mdp.reward[mdp.valid])
        assert not np.any(back.reward[~mdp.valid])
        policy = ce.MarkovPolicy.uniform(mdp)
        assert ce.expected_return(back, policy) == pytest.approx(ce.expected_return(mdp, policy), abs=1e-12)
        assert env.unwrapped.costs.fingerprint == instance.costs.fingerprint


def test_registered_lake_steps_report_exact_costs_and_truncate_at_h():
    import clhf_exact.envs.gym_register as registered

    instance = frozen_lake()
    env = gymnasium.make(registered.FROZEN_LAKE_ID)
    state, _ = env.reset(seed=0)
    assert state in instance.chairs
    rng = np.random.default_rng(0)
    total = Fraction(0)
    for h in range(instance.mdp.horizon):
        action = int(rng.integers(5))
        next_state, reward, terminated, truncated, info = env.step(action)
        assert instance.mdp.transition[state, action, next_state] > 0
        assert reward == instance.mdp.reward[state, action, next_state]
        total += Fraction(int(info["cost_exact"][0]), instance.costs.scale)
        assert info["cumulative_cost"][0] == float(total)
        assert not terminated and truncated == (h == instance.mdp.horizon - 1)
        state = next_state


def test_tabulate_agent_gives_the_agents_markov_policy():
    from clhf_exact.envs.gym_register import tabulate_agent

    instance = frozen_lake()
    table = np.random.default_rng(5).dirichlet(np.ones(5), size=25)
    policy = tabulate_agent(lambda obs: table[obs], instance.mdp)
    np.testing.assert_array_equal(policy.probs, np.broadcast_to(table, (50, 25, 5)))
    timed = tabulate_agent(lambda obs, h: int(h % 5), instance.mdp, time_dependent=True)
    assert timed.act(7, 3) == 2
    with pytest.raises(ValueError, match=r"agent\(0\): expected action probabilities \(A,\) = \(5,\)"):
        tabulate_agent(lambda obs: np.ones(5), instance.mdp)
    with pytest.raises(ValueError, match=r"agent\(0\): expected an action in \[0, 5\)"):
        tabulate_agent(lambda obs: 5, instance.mdp)
    # Gymnasium-indexed agents on an MDP with absorbing copies: the copies are observed as what they copy.
    env_id = "Taxi-v3" if "Taxi-v3" in gymnasium.registry else "Taxi-v4"
    taxi = gymnasium_mdp(gymnasium.make(env_id), horizon=5)
    seen = []
    tabulate_agent(lambda obs: seen.append(obs) or 0, taxi.mdp, observations=taxi.gym_state)
    assert max(seen) < 500 and len(seen) == 504
    # Given what gymnasium_mdp returns, the mapping is its own: a Gymnasium Q-table indexes without help.
    q_table = np.random.default_rng(2).normal(size=(500, 6))
    greedy = tabulate_agent(lambda obs: int(np.argmax(q_table[obs])), taxi)
    expected = np.argmax(q_table[taxi.gym_state], axis=1)
    np.testing.assert_array_equal(greedy.probs[0].argmax(axis=1), expected)


class _SB3Like:
    """The part of a Stable-Baselines3 model tabulate_agent uses: predict(obs, deterministic=True) → (action, state)."""

    def __init__(self, table):
        self.table, self.calls = table, []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.calls.append(deterministic)
        return np.array(self.table[observation]), None


def test_tabulate_agent_accepts_a_stable_baselines3_style_predict():
    from clhf_exact.envs.gym_register import tabulate_agent

    instance = frozen_lake()
    table = np.arange(25) % 5
    model = _SB3Like(table)
    policy = tabulate_agent(model, instance.mdp)
    np.testing.assert_array_equal(policy.probs[3].argmax(axis=1), table)
    assert all(model.calls) and len(model.calls) == 25
    # A plain callable returning predict's tuple is read the same way.
    same = tabulate_agent(lambda obs: (np.array([table[obs]]), None), instance.mdp)
    np.testing.assert_array_equal(same.probs, policy.probs)
    with pytest.raises(ValueError, match="time_dependent: an agent with predict"):
        tabulate_agent(model, instance.mdp, time_dependent=True)
    with pytest.raises(TypeError, match="agent: expected a callable"):
        tabulate_agent(42, instance.mdp)


# What the package imports ------------------------------------------------------------------------------------


@pytest.mark.integration
def test_the_package_runs_without_hypothesis_and_gymnasium():
    code = (
        "import sys, pkgutil, importlib, clhf_exact\n"
        "sys.modules['hypothesis'] = None; sys.modules['gymnasium'] = None\n"
        "skip = {'clhf_exact.envs.gym_register', 'clhf_exact.testing.strategies'}\n"
        "for m in pkgutil.walk_packages(clhf_exact.__path__, 'clhf_exact.'):\n"
        "    if m.name not in skip: importlib.import_module(m.name)\n"
        "from clhf_exact.testing import random_mdp, COST_GRID\n"
        "from clhf_exact.cli import build_parser; build_parser()\n"
    )
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stderr


def test_runtime_dependencies_leave_test_tools_to_extras():
    from _paths import REPO_ROOT

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text())["project"]
    runtime = " ".join(project["dependencies"])
    assert "hypothesis" not in runtime and "gymnasium" not in runtime
    extras = project["optional-dependencies"]
    assert any(d.startswith("gymnasium") for d in extras["gym"])
    assert any(d.startswith("hypothesis") for d in extras["testing"])
    assert {"gymnasium", "hypothesis"} <= {d.split(">")[0].split("[")[0] for d in extras["test"]}


# check --strict and --version -----------------------------------------------------------------------------------


def test_version(capsys):
    from clhf_exact.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.strip() == f"clhf-exact {ce.__version__}"


@pytest.mark.parametrize(
    "verdict, strict, code",
    [
        ("confirmed", True, 0),
        ("refuted", False, 0),
        ("refuted", True, 3),
        ("inconclusive", True, 3),
        ("not-checked", True, 0),
    ],
)
def test_check_strict_exit_codes(verdict, strict, code, monkeypatch, tmp_path, capsys):
    import clhf_exact.claims as claims
    from clhf_exact.cli import main

    results = [
        claims.ClaimResult("Theorem 2", "stated", "confirmed", "ok"),
        claims.ClaimResult("Proposition 4", "stated", verdict, "computed"),
    ]
    monkeypatch.setattr(claims, "run_all", lambda config, progress=True: (results, []))
    argv = ["check", "--out", str(tmp_path / "report"), "--no-progress"] + (["--strict"] if strict else [])
    assert main(argv) == code
    if code:
        assert f"Proposition 4 ({verdict})" in capsys.readouterr().err


# progress= on the calls that take seconds ---------------------------------------------------------------------


def test_progress_bars_name_the_stages_and_change_no_number(capsys):
    from clhf_exact import best_markov_policy, solve_chance_constrained, solve_expected_constrained

    instance = frozen_lake(horizon=8)
    quiet = solve_chance_constrained(instance.mdp, instance.costs, 0.2, solver="SCIPY")
    shown = solve_chance_constrained(instance.mdp, instance.costs, 0.2, solver="SCIPY", progress=True)
    assert shown.value == quiet.value and shown.violation_probability == quiet.violation_probability
    err = capsys.readouterr().err
    assert "C-CMDP" in err and "3/3" in err
    solve_chance_constrained(instance.mdp, instance.costs, 0.2, progress=True)
    expected = solve_expected_constrained(instance.mdp, instance.costs, solver="SCIPY", progress=True)
    assert expected.status.startswith("optimal")
    markov = best_markov_policy(instance.mdp, instance.costs, 0.2, restarts=2, iterations=3, progress=True)
    assert markov.value == best_markov_policy(instance.mdp, instance.costs, 0.2, restarts=2, iterations=3).value
    err = capsys.readouterr().err
    assert "E-CMDP" in err and "Markov C-CMDP restarts" in err and "8/8" in err
    for call in (
        lambda: solve_chance_constrained(instance.mdp, instance.costs, 0.2, progress="yes"),
        lambda: solve_expected_constrained(instance.mdp, instance.costs, progress=1),
        lambda: best_markov_policy(instance.mdp, instance.costs, 0.2, progress="no"),
    ):
        with pytest.raises(ValueError, match="^progress: expected True or False"):
            call()
