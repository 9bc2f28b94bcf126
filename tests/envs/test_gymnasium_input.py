"""``FiniteMDP.from_gymnasium`` rejects malformed toy-text tables instead of repairing them.

Each case is a tiny fake toy-text env shaped like Gymnasium's (``.unwrapped.P``, ``initial_state_distrib``,
``observation_space.n``, ``action_space.n``); the error must name ``env.unwrapped.P[s][a]`` and the bad value.
"""

from __future__ import annotations

import math
import re
import types

import gymnasium
import numpy as np
import pytest
from gymnasium import make

from clhf_exact.envs import gymnasium_tables, mdp_from_gymnasium
from clhf_exact.mdp import FiniteMDP

TAXI_ID = "Taxi-v4" if "Taxi-v4" in gymnasium.registry else "Taxi-v3"


def _fake_env(table, start=(1.0, 0.0), n_states=None, n_actions=None):
    """A two-state toy-text env whose P[1][1] is ``table`` (the rest is valid), as Gymnasium lays it out."""
    unwrapped = types.SimpleNamespace(
        P=table,
        initial_state_distrib=np.asarray(start, dtype=float),
        observation_space=types.SimpleNamespace(n=len(table) if n_states is None else n_states),
        action_space=types.SimpleNamespace(n=len(table[0]) if n_actions is None else n_actions),
    )
    return types.SimpleNamespace(unwrapped=unwrapped, spec=types.SimpleNamespace(id="Fake-v0", max_episode_steps=3))


def _table(row):
    return {0: {0: [(1.0, 1, 0.0, False)], 1: [(1.0, 0, 1.0, False)]}, 1: {0: [(1.0, 0, 0.0, False)], 1: row}}


def test_valid_fake_env_imports():
    mdp = FiniteMDP.from_gymnasium(_fake_env(_table([(0.25, 0, 2.0, False), (0.75, 1, -1.0, True)])))
    # State 1 is reached both ways: it keeps its dynamics and gets the absorbing copy 2.
    np.testing.assert_array_equal(mdp.transition[1, 1], [0.25, 0.0, 0.75])
    assert (mdp.n_states, mdp.horizon, mdp.reward[1, 1, 0], mdp.reward[1, 1, 2]) == (3, 3, 2.0, -1.0)


@pytest.mark.parametrize(
    ("row", "shown"),
    [
        ([(math.nan, 0, 0.0, False), (1.0, 1, 0.0, False)], "nan"),  # used to become the row [0, 1]
        ([(-0.5, 0, 0.0, False), (1.5, 1, 0.0, False)], "-0.5"),  # negative: used to be dropped
        ([(math.inf, 0, 0.0, False)], "inf"),
        ([(1.5, 0, 0.0, False)], "1.5"),
        ([(True, 0, 0.0, False)], "True"),
        ([("1.0", 0, 0.0, False)], "'1.0'"),
        ([(1.0, 1.7, 0.0, False)], "1.7"),  # used to be truncated to state 1
        ([(1.0, 1.0, 0.0, False)], "1.0"),
        ([(1.0, True, 0.0, False)], "True"),
        ([(1.0, "1", 0.0, False)], "'1'"),
        ([(1.0, 2, 0.0, False)], "2"),
        ([(1.0, -1, 0.0, False)], "-1"),
        ([(0.5, 0, 0.0, False), (0.4, 1, 0.0, False)], "0.9"),
        ([(0.5, 0, 0.0, False), (0.5, 0, 0.0, True), (0.5, 0, 0.0, False)], "1.5"),  # duplicates: sum still checked
        ([(1.0, 0, math.nan, False)], "nan"),
        ([(1.0, 0, -math.inf, False)], "-inf"),
        ([(1.0, 0, "1", False)], "'1'"),
        ([(1.0, 0, 0.0, "no")], "'no'"),
        ([(1.0, 0, 0.0)], "(1.0, 0, 0.0)"),
        ([], "[]"),
    ],
)
def test_bad_tuple_is_rejected_naming_state_action_and_value(row, shown):
    env = _fake_env(_table(row))
    for build in (gymnasium_tables, mdp_from_gymnasium, FiniteMDP.from_gymnasium):
        with pytest.raises(ValueError, match=re.escape("env.unwrapped.P[1][1]")) as error:
            build(env)
        assert shown in str(error.value)


def test_bad_start_distribution_and_spaces():
    table = _table([(1.0, 0, 0.0, False)])
    with pytest.raises(ValueError, match=r"initial_state_distrib.*nan"):
        gymnasium_tables(_fake_env(table, start=(math.nan, 1.0)))
    with pytest.raises(ValueError, match=r"initial_state_distrib.*sum"):
        gymnasium_tables(_fake_env(table, start=(0.5, 0.25)))
    with pytest.raises(ValueError, match=r"initial_state_distrib.*-0.5"):
        gymnasium_tables(_fake_env(table, start=(-0.5, 1.5)))
    with pytest.raises(ValueError, match=r"observation_space.n: expected 2.*got 3"):
        gymnasium_tables(_fake_env(table, n_states=3))
    with pytest.raises(ValueError, match=r"action_space.n: expected 2.*got 4"):
        gymnasium_tables(_fake_env(table, n_actions=4))
    missing_action = {0: {0: [(1.0, 0, 0.0, False)], 1: [(1.0, 0, 0.0, False)]}, 1: {0: [(1.0, 0, 0.0, False)]}}
    with pytest.raises(ValueError, match=re.escape("env.unwrapped.P[1]: expected action keys")):
        gymnasium_tables(_fake_env(missing_action, n_actions=2))


@pytest.mark.parametrize(("env_id", "shape"), [("FrozenLake-v1", (16, 4, 100)), (TAXI_ID, (504, 6, 200))])
def test_real_toy_text_envs_import_unchanged(env_id, shape):
    env = make(env_id)
    tables = gymnasium_tables(env)
    mdp = FiniteMDP.from_gymnasium(env)
    assert (mdp.n_states, mdp.n_actions, mdp.horizon) == shape
    # The transitions re-derived tuple by tuple from P with the adapter's routing of terminating steps.
    expected = np.zeros_like(mdp.transition)
    table = env.unwrapped.P
    for s in table:
        for a in table[s]:
            for prob, next_state, _, terminated in table[s][a]:
                expected[s, a, tables.terminal_index[next_state] if terminated else next_state] += prob
    absorbing = np.nonzero(tables.absorbing)[0]
    expected[absorbing] = 0.0
    expected[absorbing, :, absorbing] = 1.0
    np.testing.assert_allclose(mdp.transition, expected, rtol=0, atol=1e-15)
