"""The paper's FrozenLake (docs/design.md, Section 6.1) and the Gymnasium toy-text adapter."""

from __future__ import annotations

import types
import warnings
from fractions import Fraction

import numpy as np
import pytest

from clhf_exact import FiniteMDP, MarkovPolicy, expected_return, state_distribution, violation_probability
from clhf_exact.envs import FrozenLakeInstance, frozen_lake, gymnasium_tables, mdp_from_gymnasium
from clhf_exact.envs.frozen_lake import DOWN, LEFT, RIGHT, STAY, UP

gym = pytest.importorskip("gymnasium")

THIRD = 1 / 3


def make(env_id: str, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(env_id, **kwargs)


# Gymnasium 1.x removed Taxi-v3 in favour of Taxi-v4 (same dynamics table); older releases only have v3.
TAXI_ID = "Taxi-v4" if "Taxi-v4" in gym.registry else "Taxi-v3"


# --- the paper's FrozenLake ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lake() -> FrozenLakeInstance:
    return frozen_lake()


def test_layout_matches_design(lake):
    # docs/design.md: index 5·row + col; hole (2, 2); danger = its four neighbours; goal (4, 4); chairs.
    assert lake.shape == (5, 5)
    assert lake.hole == 12 and lake.goal == 24
    assert lake.danger == (7, 11, 13, 17)
    assert lake.chairs == (0, 4, 20)
    assert lake.state(2, 3) == 13 and lake.cell(13) == (2, 3)
    kinds = lake.cell_kinds()
    assert kinds[2, 2] == "hole" and kinds[4, 4] == "goal" and kinds[0, 4] == "chair" and kinds[3, 2] == "danger"
    assert (kinds == "").sum() == 25 - 1 - 1 - 4 - 3


def test_defaults(lake):
    mdp = lake.mdp
    assert (mdp.n_states, mdp.n_actions, mdp.horizon) == (25, 5, 50)
    assert lake.delta == 0.1
    np.testing.assert_array_equal(lake.costs.thresholds, [0.0])
    np.testing.assert_allclose(mdp.initial[[0, 4, 20]], THIRD)
    assert mdp.initial.sum() == pytest.approx(1.0) and np.count_nonzero(mdp.initial) == 3
    np.testing.assert_allclose(mdp.transition.sum(axis=2), 1.0, atol=1e-15)


def test_hole_is_absorbing(lake):
    t = lake.mdp.transition
    np.testing.assert_array_equal(t[12, :, 12], 1.0)
    assert np.all(lake.mdp.expected_reward[12] == 0)


def test_stay_stays(lake):
    np.testing.assert_array_equal(lake.mdp.transition[:, STAY, :], np.eye(25))


@pytest.mark.parametrize(
    "state, action, expected",
    [
        # (0, 0) UP: intended UP and perpendicular LEFT both hit the wall (stay), RIGHT reaches (0, 1).
        (0, UP, {0: 2 * THIRD, 1: THIRD}),
        # (1, 1) RIGHT: intended (1, 2) danger; perpendiculars UP (0, 1) and DOWN (2, 1) danger.
        (6, RIGHT, {7: THIRD, 1: THIRD, 11: THIRD}),
        # (1, 2) DOWN: intended is the hole (2, 2); perpendiculars LEFT (1, 1) and RIGHT (1, 3).
        (7, DOWN, {12: THIRD, 6: THIRD, 8: THIRD}),
        # (2, 0) LEFT: intended hits the wall; perpendiculars UP (1, 0) and DOWN (3, 0).
        (10, LEFT, {10: THIRD, 5: THIRD, 15: THIRD}),
        # (4, 4) RIGHT: intended and perpendicular DOWN hit walls, UP reaches (3, 4).
        (24, RIGHT, {24: 2 * THIRD, 19: THIRD}),
        # (3, 4) DOWN: intended is the goal; LEFT (3, 3); RIGHT is the wall.
        (19, DOWN, {24: THIRD, 18: THIRD, 19: THIRD}),
    ],
)
def test_transitions_by_hand(lake, state, action, expected):
    # Section 6.1: chosen direction w.p. 1/3, each perpendicular ("left or right of it") w.p. 1/3.
    row = lake.mdp.transition[state, action]
    want = np.zeros(25)
    for next_state, probability in expected.items():
        want[next_state] = probability
    np.testing.assert_allclose(row, want, atol=1e-15)


def test_goal_reward_and_not_absorbing(lake):
    mdp = lake.mdp
    # docs/design.md: reward 1 on every step whose next state is the goal, so STAY at the goal collects 1.
    assert mdp.reward[24, STAY, 24] == 1.0 and mdp.expected_reward[24, STAY] == 1.0
    assert mdp.expected_reward[24, RIGHT] == pytest.approx(2 * THIRD)
    assert mdp.expected_reward[19, DOWN] == pytest.approx(THIRD)
    assert mdp.transition[24, UP, 19] > 0
    assert np.all(mdp.reward[:, :, :24] == 0)


def test_cost_values(lake):
    costs = lake.costs.values
    assert costs.shape == (1, 25, 5, 25) and not costs.flags.writeable
    # c(s, a, s') = 0.2 if s' is a danger zone, else -0.3 (also inside the hole, which is not a danger zone).
    assert costs[0, 6, RIGHT, 7] == 0.2 and costs[0, 6, RIGHT, 1] == -0.3 and costs[0, 12, UP, 12] == -0.3
    np.testing.assert_array_equal(np.unique(costs[0][:, :, [7, 11, 13, 17]]), [0.2])
    assert lake.costs.scale == 10
    assert set(np.unique(lake.costs.integer_values)) == {-3, 2}


def test_violation_needs_more_than_30_danger_steps(lake):
    # 0.2·d − 0.3·(50 − d) > 0 ⟺ d > 30; d = 30 is the exact tie ν = 0, which is safe.
    def trajectory(d):
        states = np.array([[6] + [7] * d + [6] * (50 - d)])
        return states, np.full((1, 50), STAY)

    assert not lake.costs.violates(*trajectory(30))[0]
    assert lake.costs.violates(*trajectory(31))[0]
    assert lake.costs.nu(*trajectory(30))[0] == 0.0


def test_uniform_policy_values(lake):
    uniform = MarkovPolicy.uniform(lake.mdp)
    assert 0 <= violation_probability(lake.mdp, uniform, lake.costs) < 1e-6
    assert 0 < expected_return(lake.mdp, uniform) < 50


def test_parameters():
    lake = frozen_lake(
        horizon=7, danger_cost=0.5, safe_cost=-0.25, threshold=0.75, delta=0.2, slip=0.1, goal_reward=2.0
    )
    assert lake.mdp.horizon == 7 and lake.delta == 0.2 and lake.costs.scale == 4
    np.testing.assert_allclose(lake.mdp.transition[6, RIGHT, [7, 1, 11]], [0.8, 0.1, 0.1])
    assert lake.mdp.reward[24, STAY, 24] == 2.0
    np.testing.assert_array_equal(lake.costs.thresholds, [0.75])
    deterministic = frozen_lake(slip=0)
    assert deterministic.mdp.transition[6, RIGHT, 7] == 1.0


def test_fraction_costs_are_exact():
    exact = frozen_lake(danger_cost=Fraction(1, 5), safe_cost=Fraction(-3, 10), threshold=Fraction(1, 10))
    floats = frozen_lake(threshold=0.1)
    np.testing.assert_array_equal(exact.costs.integer_values, floats.costs.integer_values)
    np.testing.assert_array_equal(exact.costs.integer_thresholds, floats.costs.integer_thresholds)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"danger_cost": 1.5}, "danger_cost"),
        ({"safe_cost": "x"}, "safe_cost"),
        ({"danger_cost": 0.123456789123}, "danger_cost"),
        ({"threshold": float("nan")}, "threshold"),
        ({"delta": 1.0}, "delta"),
        ({"slip": 0.6}, "slip"),
        ({"goal_reward": float("inf")}, "goal_reward"),
    ],
)
def test_invalid_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        frozen_lake(**kwargs)


def test_render_values(lake):
    values = np.arange(25.0)
    grid = lake.render_values(values)
    assert grid.shape == (5, 5) and grid[2, 3] == 13
    with pytest.raises(ValueError, match="values"):
        lake.render_values(np.zeros(24))
    with pytest.raises(ValueError, match="row"):
        lake.state(5, 0)


# --- Gymnasium toy-text adapter --------------------------------------------------------------------


def _check_absorbing(mdp: FiniteMDP, absorbing: np.ndarray):
    states = np.nonzero(absorbing)[0]
    np.testing.assert_array_equal(mdp.transition[states, :, states], 1.0)
    assert np.all(mdp.reward[states] == 0)


def test_frozen_lake_4x4():
    env = make("FrozenLake-v1", is_slippery=True)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env)
    assert (mdp.n_states, mdp.n_actions, mdp.horizon) == (16, 4, 100)  # spec.max_episode_steps
    np.testing.assert_allclose(mdp.transition.sum(axis=2), 1.0, atol=1e-12)
    # Holes 5, 7, 11, 12 and goal 15 are reached only by terminating steps: absorbing in place, no copies.
    assert np.nonzero(tables.absorbing)[0].tolist() == [5, 7, 11, 12, 15]
    np.testing.assert_array_equal(tables.gym_state, np.arange(16))
    _check_absorbing(mdp, tables.absorbing)
    # P[0][LEFT] lists state 0 twice (LEFT and UP both bump): the duplicates are summed.
    np.testing.assert_allclose(mdp.transition[0, 0, [0, 4]], [2 * THIRD, THIRD])
    assert mdp.reward[14, 2, 15] == 1.0 and mdp.expected_reward[14, 2] == pytest.approx(THIRD)
    np.testing.assert_array_equal(mdp.initial, np.eye(16)[0])
    assert FiniteMDP.from_gymnasium(env, horizon=5).fingerprint == mdp.with_horizon(5).fingerprint


def test_frozen_lake_8x8():
    env = make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env, horizon=10)
    assert (mdp.n_states, mdp.n_actions) == (64, 4)
    holes = [i for i, c in enumerate("".join(r.decode() for r in env.unwrapped.desc.ravel())) if c in "HG"]
    assert np.nonzero(tables.absorbing)[0].tolist() == holes
    _check_absorbing(mdp, tables.absorbing)


def test_cliff_walking():
    env = make("CliffWalking-v1")
    with pytest.raises(ValueError, match="horizon"):
        mdp_from_gymnasium(env)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env, horizon=30)
    assert (mdp.n_states, mdp.n_actions, mdp.horizon) == (48, 4, 30)
    np.testing.assert_allclose(mdp.transition.sum(axis=2), 1.0)
    assert np.nonzero(tables.absorbing)[0].tolist() == [47]
    _check_absorbing(mdp, tables.absorbing)
    # From (2, 11) DOWN (action 2) terminates at the goal 47 with reward -1; stepping into the cliff
    # from the start (action 1, RIGHT) sends the agent back to 36 with reward -100.
    assert mdp.transition[35, 2, 47] == 1.0 and mdp.reward[35, 2, 47] == -1
    assert mdp.transition[36, 1, 36] == 1.0 and mdp.reward[36, 1, 36] == -100


def test_taxi():
    env = make(TAXI_ID)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env)
    # Each state with the passenger delivered is entered by the terminating drop-off and by moving the taxi
    # around afterwards, so each of the 4 gets an absorbing copy, appended as indices 500..503.
    assert (mdp.n_states, mdp.n_actions, mdp.horizon) == (504, 6, 200)
    copies = tables.gym_state[500:]
    assert np.all(tables.absorbing[500:]) and not np.any(tables.absorbing[:500])
    np.testing.assert_array_equal(tables.terminal_index[copies], np.arange(500, 504))
    assert np.all(tables.terminal_index[np.setdiff1d(np.arange(500), copies)] == -1)
    _check_absorbing(mdp, tables.absorbing)
    np.testing.assert_allclose(mdp.transition.sum(axis=2), 1.0)
    assert mdp.initial[500:].sum() == 0 and mdp.initial.sum() == pytest.approx(1.0)
    # The drop-off steps: into the copies with reward 20.
    table = env.unwrapped.P
    dropoffs = [(s, a, int(ns), r) for s in table for a in table[s] for _, ns, r, t in table[s][a] if t]
    assert len(dropoffs) > 0
    for s, a, next_state, reward in dropoffs:
        copy = tables.terminal_index[next_state]
        assert mdp.transition[s, a, copy] == 1.0 and mdp.reward[s, a, copy] == reward == 20
    assert tables.index(copies[0], True) == 500 and tables.index(copies[0], False) == copies[0]


def test_taxi_builds_fast():
    import time

    env = make(TAXI_ID)
    start = time.perf_counter()
    mdp_from_gymnasium(env)
    assert time.perf_counter() - start < 2.0


def _fake_env(table, start, max_steps=None):
    unwrapped = types.SimpleNamespace(P=table, initial_state_distrib=np.asarray(start, dtype=float))
    return types.SimpleNamespace(
        unwrapped=unwrapped, spec=types.SimpleNamespace(id="Fake", max_episode_steps=max_steps)
    )


def test_index_mapping_and_duplicates():
    # State 1 is entered both by a non-terminating step (from 0, action 0) and by a terminating one
    # (from 0, action 1): it keeps its dynamics and gets an absorbing copy, index 3. State 2 is entered only
    # by terminating steps: absorbing in place. Action 1 of state 0 lists next state 2 twice, rewards 1 and 3.
    # The zero-probability terminating entry into the start state 0 cannot happen and creates no copy.
    table = {
        0: {0: [(1.0, 1, 0.0, False)], 1: [(0.5, 1, 5.0, True), (0.25, 2, 1.0, True), (0.25, 2, 3.0, True)]},
        1: {0: [(1.0, 0, -1.0, False)], 1: [(1.0, 2, 0.0, True)]},
        2: {0: [(1.0, 0, 7.0, False)], 1: [(1.0, 1, 7.0, False), (0.0, 0, 9.0, True)]},
    }
    env = _fake_env(table, [1, 0, 0], max_steps=4)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env)
    assert mdp.horizon == 4 and mdp.n_states == 4
    np.testing.assert_array_equal(tables.gym_state, [0, 1, 2, 1])
    np.testing.assert_array_equal(tables.terminal_index, [-1, 3, 2])
    np.testing.assert_array_equal(tables.absorbing, [False, False, True, True])
    np.testing.assert_allclose(mdp.transition[0, 1], [0, 0, 0.5, 0.5])
    assert mdp.reward[0, 1, 3] == 5.0 and mdp.reward[0, 1, 2] == 2.0  # mean of the merged rewards 1 and 3
    assert mdp.expected_reward[0, 1] == pytest.approx(0.5 * 5 + 0.25 * 1 + 0.25 * 3)
    np.testing.assert_allclose(mdp.transition[1, 0], [1, 0, 0, 0])
    _check_absorbing(mdp, tables.absorbing)
    np.testing.assert_array_equal(tables.index([0, 1, 1, 2], [False, False, True, True]), [0, 1, 3, 2])
    with pytest.raises(ValueError, match="terminated"):
        tables.index(0, True)
    with pytest.raises(ValueError, match="observations"):
        tables.index(5, False)


def test_not_a_toy_text_env():
    with pytest.raises(ValueError, match="env"):
        gymnasium_tables(types.SimpleNamespace(unwrapped=object()))


# --- exact engine vs Gymnasium's own step() ------------------------------------------------------------


def _goal_seeking_logits(mdp: FiniteMDP, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Seeded random logits plus a bonus on the action of the H-step reward-optimal policy."""
    logits = rng.normal(size=(mdp.horizon, mdp.n_states, mdp.n_actions))
    values = np.zeros(mdp.n_states)
    for h in range(mdp.horizon - 1, -1, -1):
        q_values = mdp.expected_reward + mdp.transition @ values
        logits[h, np.arange(mdp.n_states), q_values.argmax(axis=1)] += scale
        values = q_values.max(axis=1)
    return logits


def _rollouts(env, tables, policy: MarkovPolicy, n_episodes: int, seed: int):
    """Final MDP state index and return of episodes of ``env.step``, actions drawn from ``policy``."""
    rng = np.random.default_rng(seed)
    horizon = policy.horizon
    cdf = np.cumsum(policy.probs, axis=2)
    cdf[..., -1] = 1.0
    uniforms = rng.random((n_episodes, horizon))
    finals = np.empty(n_episodes, dtype=np.int64)
    returns = np.zeros(n_episodes)
    env.reset(seed=seed)
    for k in range(n_episodes):
        state, _ = env.reset()
        terminated = False
        for h in range(horizon):
            action = int(np.searchsorted(cdf[h, state], uniforms[k, h], side="right"))
            state, reward, terminated, truncated, _ = env.step(action)
            returns[k] += reward
            if terminated or truncated:
                break
        finals[k] = tables.index(state, terminated)
    return finals, returns


def test_goal_probability_matches_gymnasium_rollouts():
    horizon, n_episodes, seed = 30, 20_000, 2024
    env = make("FrozenLake-v1", map_name="4x4", is_slippery=True)
    tables = gymnasium_tables(env)
    mdp = mdp_from_gymnasium(env, horizon=horizon)
    rng = np.random.default_rng(seed)
    policy = MarkovPolicy.from_logits(_goal_seeking_logits(mdp, rng, scale=6.0))
    # P(goal reached within H steps) = P(S_{H+1} = goal) because the goal is absorbing in the MDP.
    exact = state_distribution(mdp, policy)[horizon]
    finals, returns = _rollouts(env, tables, policy, n_episodes, seed + 1)
    empirical = np.bincount(finals, minlength=mdp.n_states) / n_episodes
    goal, holes = 15, [5, 7, 11, 12]
    assert 0.1 < exact[goal] < 0.9  # a mid-range probability: the comparison is not trivially passed
    # The goal and the holes, then the law of the final state (which also checks the index mapping).
    events = [("goal", [goal]), ("hole", holes)] + [(f"state {s}", [s]) for s in range(mdp.n_states)]
    for name, states in events:
        p, p_hat = exact[states].sum(), empirical[states].sum()
        standard_error = np.sqrt(p * (1 - p) / n_episodes)
        assert abs(p_hat - p) <= 4 * standard_error, (name, p, p_hat, standard_error)
    assert expected_return(mdp, policy) == pytest.approx(exact[goal], abs=1e-12)
    assert abs(returns.mean() - exact[goal]) < 4 * np.sqrt(exact[goal] * (1 - exact[goal]) / n_episodes)
