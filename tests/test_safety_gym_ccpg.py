"""CCPG with PPO on Safety-Gymnasium (Section 6.2, Figure 5): :mod:`clhf_exact.experiments.safety_gym_ccpg`.

The unmarked tests run on the server's stand-in environment ``clhf-fake-v0`` under the current interpreter (no
simulator needed); the ``safety_gym`` test runs two tiny iterations on SafetyPointGoal1 and is skipped, naming
``clhf-exact safety-gym setup``, when the simulator's venv is absent.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import torch

from clhf_exact.decision import NeuralDecisionFunction
from clhf_exact.envs import _safety_gym_server as protocol
from clhf_exact.envs import safety_gym as sg
from clhf_exact.experiments import safety_gym_ccpg as ccpg
from clhf_exact.experiments import safety_gym_figure5 as figure5
from clhf_exact.experiments.reporting import moving_average
from clhf_exact.metrics import classification_metrics

FAKE = protocol.FAKE_ENV_ID
TINY = ccpg.CCPGConfig.quick(iterations=2, episodes=3, horizon=6, ppo_epochs=2, minibatches=2,
                             demo_trajectories=10, demo_horizon=6, train_trajectories=6, learner_epochs=2)


@pytest.fixture(scope="module")
def fake_env():
    with sg.SafetyGymEnv(FAKE, n_envs=TINY.episodes, horizon=TINY.horizon, python=sys.executable) as env:
        yield env


def _learned(n_heads: int = 2, seed: int = 3) -> ccpg.LearnedCost:
    decision = NeuralDecisionFunction(122, lambda states, actions: None, n_heads=n_heads, hidden=8, seed=seed)
    return ccpg.LearnedCost(decision, np.zeros(122), np.ones(122))


@pytest.mark.parametrize("overrides, name", [
    ({"iterations": 0}, "iterations"), ({"episodes": 1.5}, "episodes"), ({"delta": 1.0}, "delta"),
    ({"delta": -0.1}, "delta"), ({"gae": 2}, "gae"), ({"learning_rate": 0}, "learning_rate"),
    ({"dual_learning_rate": math.nan}, "dual_learning_rate"), ({"entropy": -1}, "entropy"),
    ({"train_trajectories": 200}, "train_trajectories"), ({"hidden": True}, "hidden"),
])
def test_config_validation_names_the_argument(overrides, name):
    with pytest.raises(ValueError, match=f"^{name}: expected"):
        ccpg.CCPGConfig(**overrides)


def test_bad_run_arguments_raise(fake_env):
    with pytest.raises(ValueError, match="^seed: expected"):
        ccpg.train_ccpg(fake_env, ccpg.TrueCost(fake_env.thresholds), TINY, -1)
    with pytest.raises(ValueError, match="^cost: expected"):
        ccpg.train_ccpg(fake_env, "true", TINY, 0)
    with pytest.raises(ValueError, match="^config: expected"):
        ccpg.train_ccpg(fake_env, ccpg.TrueCost(fake_env.thresholds), {"iterations": 2}, 0)
    with pytest.raises(ValueError, match="^env: expected n_envs"):
        ccpg.train_ccpg(fake_env, ccpg.TrueCost(fake_env.thresholds), ccpg.CCPGConfig(**{**TINY.params(),
                                                                                        "episodes": 4}), 0)
    with pytest.raises(ValueError, match="^thresholds: expected"):
        ccpg.TrueCost([])
    with pytest.raises(ValueError, match="^mean, std: expected"):
        ccpg.LearnedCost(_learned().decision, np.zeros(3), np.ones(3))
    with pytest.raises(ValueError, match="^cost: expected"):
        ccpg.ccpg_point(cost="predicted", seed=0, **TINY.params())
    with pytest.raises(ValueError, match="^costs: expected"):
        figure5.run_experiment(TINY, costs=("learned", "bogus"), python=sys.executable)
    with pytest.raises(ValueError, match="^seeds: expected"):
        figure5.run_experiment(TINY, seeds=[1, 1], python=sys.executable)


def test_two_iterations_shapes_reproducibility_and_true_violations(fake_env):
    runs = [ccpg.train_ccpg(fake_env, ccpg.TrueCost(fake_env.thresholds), TINY, seed) for seed in (0, 0, 1)]
    first = runs[0]
    assert len(first) == 2
    for name in ccpg.HISTORY_FIELDS:
        assert getattr(first, name).shape == (2,)
    np.testing.assert_array_equal(first.env_steps, [18, 36])
    assert np.all(np.isnan(first.f1)) and np.all(np.isnan(first.learned_violation))
    assert first.multiplier[0] == pytest.approx(math.log(2))  # λ = softplus(0) at the start (line 1)
    for name in set(ccpg.HISTORY_FIELDS) - {"wall_time"}:
        np.testing.assert_array_equal(getattr(first, name), getattr(runs[1], name))
    assert not np.array_equal(first.return_mean, runs[2].return_mean)
    assert np.all((0 <= first.violation_mean) & (first.violation_mean <= 1))


def test_shared_ppo_update_keeps_the_numbers(fake_env):
    # Recorded on the stand-in (seed 4, TINY) with the PPO loop as it was before clhf_exact.ppo.ppo_update was shared
    # (bit for bit the same on the machine that recorded them; the tolerance only allows for another BLAS).
    history = ccpg.train_ccpg(fake_env, ccpg.TrueCost(fake_env.thresholds), TINY, 4)
    np.testing.assert_allclose(history.return_mean, [-3.8725322294526046, -3.6075839470646733], rtol=1e-6)
    np.testing.assert_allclose(history.multiplier, [0.6931471805599453, 0.6684596480132863], rtol=1e-6)
    np.testing.assert_array_equal(history.violation_mean, [0.0, 0.0])


def test_learned_cost_run_records_f1_of_the_learned_prediction(fake_env):
    cost = _learned()
    history = ccpg.train_ccpg(fake_env, cost, TINY, 0)
    again = ccpg.train_ccpg(fake_env, _learned(), TINY, 0)
    np.testing.assert_array_equal(history.f1, again.f1)
    np.testing.assert_array_equal(history.return_mean, again.return_mean)
    assert np.all((0 <= history.learned_violation) & (history.learned_violation <= 1))
    # The per-step learned costs are the decision function's ĉ on the standardised (s, a, s') features.
    obs, actions, next_obs = np.zeros((2, 60)), np.full((2, 2), 0.5), np.ones((2, 60))
    features = torch.from_numpy(np.concatenate([obs, actions, next_obs], axis=1)[:, None, :])
    with torch.no_grad():
        expected = cost.decision.step_costs(features)[:, 0].numpy()
    np.testing.assert_allclose(cost.step_costs(None, obs, actions, next_obs), expected)
    assert cost.thresholds.tolist() == [0.0, 0.0]


def test_f1_matches_classification_metrics():
    rng = np.random.default_rng(0)
    predicted, actual = rng.random(50) < 0.4, rng.random(50) < 0.3
    table = classification_metrics(predicted, actual)
    scores = ccpg.violation_metrics(predicted, actual)
    assert scores == {"f1": table.f1, "recall": table.recall, "precision": table.precision}
    assert scores["f1"] == pytest.approx(2 * np.sum(predicted & actual) / (predicted.sum() + actual.sum()))


def test_moving_average_and_history_flattening():
    np.testing.assert_allclose(moving_average([1, 2, 3, np.nan, 5], 2), [1, 1.5, 2.5, 3, 5])
    history = ccpg.CCPGHistory(**{name: np.arange(12.0) + i for i, name in enumerate(ccpg.HISTORY_FIELDS)})
    restored = ccpg.CCPGHistory.from_flat(json.loads(json.dumps(history.flat())))
    for name in ccpg.HISTORY_FIELDS:
        np.testing.assert_array_equal(getattr(restored, name), getattr(history, name))
    with pytest.raises(ValueError, match="^history: expected fields of one length"):
        ccpg.CCPGHistory(**{name: np.arange(3.0 + (name == "f1")) for name in ccpg.HISTORY_FIELDS})


def test_experiment_on_the_stand_in_saves_reloads_and_resumes(tmp_path):
    kwargs = {"costs": ("learned", "true"), "seeds": 2, "env_id": FAKE, "data_dir": tmp_path / "data",
              "python": sys.executable, "backend": "serial", "progress": False}
    report = figure5.run_experiment(TINY, tmp_path / "out", **kwargs)
    assert report.sweep.ok and len(report.sweep.computed) == 4
    assert report.figure.exists() and report.markdown.read_text().startswith("# CCPG with PPO on clhf-fake-v0")
    loaded = figure5.load_results(report.json)
    assert loaded.config == TINY and len(loaded.runs) == 4
    for run, saved in zip(report.results.runs, loaded.runs):
        assert (run.cost, run.seed) == (saved.cost, saved.seed)
        np.testing.assert_array_equal(run.history.return_mean, saved.history.return_mean)
        np.testing.assert_array_equal(run.history.f1, saved.history.f1)
    learned = [run for run in loaded.runs if run.cost == "learned"]
    assert all(np.isfinite(run.learner["learner_accuracy"]) for run in learned)
    assert {row["cost"] for row in figure5.summarise(loaded.runs)} == {"learned", "true"}
    rerun = figure5.run_experiment(TINY, tmp_path / "out", **kwargs)
    assert len(rerun.sweep.reused) == 4 and not rerun.sweep.computed
    with pytest.raises(ValueError, match="^path: expected"):
        (tmp_path / "other.json").write_text("{}")
        figure5.load_results(tmp_path / "other.json")


def test_command_line_parser_and_presets():
    from clhf_exact.cli import build_parser

    args = build_parser().parse_args(["safety-gym", "ccpg", "--cost", "true", "--seeds", "2", "--iterations", "7",
                                      "--episodes-per-iteration", "4", "--dual-learning-rate", "10", "--paper"])
    assert args.handler is figure5._run_ccpg and (args.cost, args.seeds, args.iterations) == ("true", 2, 7)
    assert args.dual_learning_rate == 10.0
    paper = ccpg.CCPGConfig.paper()
    assert (paper.iterations, paper.episodes, paper.horizon, paper.delta) == (500, 16, 200, 0.1)
    assert paper.env_steps == 1_600_000 and ccpg.CCPGConfig().env_steps == 40 * 8 * 200


@pytest.mark.safety_gym
def test_safety_gym_tiny_ccpg_run(simulator_python):
    config = ccpg.CCPGConfig.quick(iterations=2, episodes=2, horizon=5)
    with sg.SafetyGymEnv(ccpg.GOAL1, n_envs=2, horizon=5, python=simulator_python) as env:
        history = ccpg.train_ccpg(env, ccpg.TrueCost(env.thresholds), config, 0)
        learned = ccpg.train_ccpg(env, _learned(n_heads=1), config, 0)
    assert len(history) == 2 and np.all(np.isfinite(history.return_mean))
    np.testing.assert_array_equal(history.env_steps, [10, 20])
    assert np.all((0 <= learned.learned_violation) & (learned.learned_violation <= 1))


def test_learned_step_costs_sum_to_the_decision_functions_head_sums():
    # Cross-check: ĉ applied step by step in the rollout (LearnedCost) against d_w's own trajectory sums on the
    # standardised features of the pool (StepFeatures), i.e. the feature order, standardisation and batch-norm mode.
    from clhf_exact.experiments.safety_gym import StepFeatures

    rng = np.random.default_rng(4)
    k, h = 5, 4
    data = sg.TrajectoryData(FAKE, rng.normal(3.0, 2.0, size=(k, h + 1, 60)), rng.uniform(-1, 1, size=(k, h, 2)),
                             rng.normal(size=(k, h)), np.zeros((k, h, 1), dtype=np.int8), np.array([0]), ("hazards",),
                             np.zeros((k, h, 0)), (), np.arange(k))
    features = StepFeatures(data, np.arange(3))
    decision = NeuralDecisionFunction(features.dim, features, n_heads=2, hidden=8, seed=1)
    decision.network.train()
    with torch.no_grad():  # a training-mode pass moves batch norm's running statistics away from their defaults
        decision.network(torch.from_numpy(features(*features.indices(np.arange(k))).reshape(k * h, -1)))
    cost = ccpg.LearnedCost(decision, features.mean, features.std)
    stepwise = sum(cost.step_costs(None, data.observations[:, t], data.actions[:, t], data.observations[:, t + 1])
                   for t in range(h))
    np.testing.assert_allclose(stepwise, decision.head_sums(*features.indices(np.arange(k))), atol=1e-10)
