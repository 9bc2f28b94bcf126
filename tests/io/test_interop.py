"""Trajectories and feedback datasets to and from imitation's TrajectoryWithRew and Minari-style
episodes, duck-typed (imitation and minari are not installed here: plain stand-ins with their field names)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact.envs import frozen_lake
from clhf_exact.io.interop import from_imitation, from_minari_episodes, to_imitation, to_minari_episodes
from clhf_exact.learning.feedback import ClearFeedback, FeedbackDataset, collect_iid, sample_trajectories


@dataclasses.dataclass(frozen=True)
class StandInTrajectoryWithRew:
    """The fields of imitation.data.types.TrajectoryWithRew."""

    obs: np.ndarray
    acts: np.ndarray
    infos: np.ndarray | None
    terminal: bool
    rews: np.ndarray


@pytest.fixture(scope="module")
def dataset():
    lake = frozen_lake()
    rng = np.random.default_rng(0)
    return lake, collect_iid(lake.mdp, ce.MarkovPolicy.uniform(lake.mdp), lake.costs, ClearFeedback(), 12, rng)


def _same_dataset(a: FeedbackDataset, b: FeedbackDataset) -> None:
    for name in ("states", "actions", "labels", "nu"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_imitation_round_trip_keeps_labels_and_rewards(dataset):
    lake, data = dataset
    exported = to_imitation(data, lake.mdp, factory=StandInTrajectoryWithRew)
    assert len(exported) == len(data) and exported[0].obs.shape == (51,) and exported[0].acts.shape == (50,)
    k = 3
    states, actions = data.states[k], data.actions[k]
    expected = lake.mdp.reward[states[:-1], actions, states[1:]].astype(np.float32)
    np.testing.assert_array_equal(exported[k].rews, expected)
    assert exported[k].infos[0] == {"label": int(data.labels[k]), "nu": float(data.nu[k])}
    back = from_imitation(exported)
    assert isinstance(back, FeedbackDataset)
    _same_dataset(back, data)


def test_imitation_without_the_package_says_what_to_do(dataset):
    lake, data = dataset
    try:
        import imitation  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install imitation"):
            to_imitation(data, lake.mdp)


def test_minari_round_trip_and_plain_trajectories(dataset):
    lake, data = dataset
    episodes = to_minari_episodes(data, lake.mdp)
    assert set(episodes[0]) == {"id", "observations", "actions", "rewards", "terminations", "truncations", "infos"}
    assert episodes[0]["truncations"][-1] and not episodes[0]["terminations"].any()
    _same_dataset(from_minari_episodes(episodes), data)
    trajectories = sample_trajectories(lake.mdp, ce.MarkovPolicy.uniform(lake.mdp), 4, np.random.default_rng(1))
    back = from_minari_episodes(to_minari_episodes(trajectories, lake.mdp))
    assert isinstance(back, ce.trajectories.Trajectories)
    np.testing.assert_array_equal(back.states, trajectories.states)


def test_terminated_gymnasium_episodes_are_padded_through_the_mapping():
    gymnasium = pytest.importorskip("gymnasium")
    from clhf_exact.envs import gymnasium_mdp

    env = gymnasium.make("FrozenLake-v1")
    mapping = gymnasium_mdp(env, horizon=30)
    rng = np.random.default_rng(2)
    episodes = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        observations, actions, terminations = [obs], [], []
        for _ in range(30):
            action = int(rng.integers(4))
            obs, _, terminated, _, _ = env.step(action)
            observations.append(obs)
            actions.append(action)
            terminations.append(terminated)
            if terminated:
                break
        episodes.append(
            {
                "observations": np.array(observations),
                "actions": np.array(actions),
                "terminations": np.array(terminations),
            }
        )
    assert any(len(e["actions"]) < 30 for e in episodes)
    trajectories = from_minari_episodes(episodes, mapping=mapping)
    assert trajectories.states.shape == (20, 31)
    # Every read trajectory is a trajectory of the MDP: positive probability under the uniform policy.
    assert np.all(trajectories.probabilities(mapping.mdp, ce.MarkovPolicy.uniform(mapping.mdp)) > 0)
    short = [e for e in episodes if len(e["actions"]) < 30]
    with pytest.raises(ValueError, match=r"episodes\[0\]: expected 30 steps \(H\), got \d+; only an episode"):
        from_minari_episodes(short, horizon=30)
    if len({len(e["actions"]) for e in short}) > 1:
        with pytest.raises(ValueError, match="expected episodes of one length H"):
            from_minari_episodes(short)
    bad = dict(episodes[0], terminations=np.ones(len(episodes[0]["actions"]), dtype=bool))
    if len(bad["actions"]) > 1:
        with pytest.raises(ValueError, match="at most the last step to terminate"):
            from_minari_episodes([bad], mapping=mapping)


def test_wrong_inputs_are_named():
    with pytest.raises(TypeError, match=r"trajectories\[0\]: expected an object with obs and acts"):
        from_imitation([{"obs": [0, 1]}])
    with pytest.raises(TypeError, match="data: expected a clhf_exact Trajectories or FeedbackDataset"):
        to_minari_episodes([1, 2], frozen_lake().mdp)
    with pytest.raises(ValueError, match="expected at least one episode"):
        from_minari_episodes([])
