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

from clhf_exact.envs import _safety_gym_server as protocol
from clhf_exact.envs import safety_gym as sg
from clhf_exact.experiments import safety_gym_ccpg as ccpg
from clhf_exact.experiments import safety_gym_figure5 as figure5
from clhf_exact.experiments.reporting import moving_average
from clhf_exact.learning.decision import NeuralDecisionFunction
from clhf_exact.learning.metrics import classification_metrics

pytestmark = pytest.mark.integration

FAKE = protocol.FAKE_ENV_ID
TINY = ccpg.CCPGConfig.quick(
    iterations=2,
    episodes=3,
    horizon=6,
    ppo_epochs=2,
    minibatches=2,
    demo_trajectories=10,
    demo_horizon=6,
    train_trajectories=6,
    learner_epochs=2,
)


@pytest.fixture(scope="module")
def fake_env():
    with sg.SafetyGymEnv(FAKE, n_envs=TINY.episodes, horizon=TINY.horizon, python=sys.executable) as env:
        yield env


def _learned(n_heads: int = 2, seed: int = 3) -> ccpg.LearnedCost:
    decision = NeuralDecisionFunction(122, lambda states, actions: None, n_heads=n_heads, hidden=8, seed=seed)
    return ccpg.LearnedCost(decision, np.zeros(122), np.ones(122))


@pytest.mark.parametrize(
    "overrides, name",
    [
        ({"iterations": 0}, "iterations"),
        ({"episodes": 1.5}, "episodes"),
        ({"delta": 1.0}, "delta"),
        ({"delta": -0.1}, "delta"),
        ({"gae": 2}, "gae"),
        ({"learning_rate": 0}, "learning_rate"),
        ({"dual_learning_rate": math.nan}, "dual_learning_rate"),
        ({"entropy": -1}, "entropy"),
        ({"train_trajectories": 200}, "train_trajectories"),
        ({"hidden": True}, "hidden"),
    ],
)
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
        ccpg.train_ccpg(
            fake_env, ccpg.TrueCost(fake_env.thresholds), ccpg.CCPGConfig(**{**TINY.params(), "episodes": 4}), 0
        )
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
    # Recorded on the stand-in (seed 4, TINY) with the PPO loop as it was before clhf_exact.learning.ppo.ppo_update was shared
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
    kwargs = {
        "costs": ("learned", "true"),
        "seeds": 2,
        "env_id": FAKE,
        "data_dir": tmp_path / "data",
        "python": sys.executable,
        "backend": "serial",
        "progress": False,
    }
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

    args = build_parser().parse_args(
        [
            "safety-gym",
            "ccpg",
            "--cost",
            "true",
            "--seeds",
            "2",
            "--iterations",
            "7",
            "--episodes-per-iteration",
            "4",
            "--dual-learning-rate",
            "10",
            "--paper",
        ]
    )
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
    data = sg.TrajectoryData(
        FAKE,
        rng.normal(3.0, 2.0, size=(k, h + 1, 60)),
        rng.uniform(-1, 1, size=(k, h, 2)),
        rng.normal(size=(k, h)),
        np.zeros((k, h, 1), dtype=np.int8),
        np.array([0]),
        ("hazards",),
        np.zeros((k, h, 0)),
        (),
        np.arange(k),
    )
    features = StepFeatures(data, np.arange(3))
    decision = NeuralDecisionFunction(features.dim, features, n_heads=2, hidden=8, seed=1)
    decision.network.train()
    with torch.no_grad():  # a training-mode pass moves batch norm's running statistics away from their defaults
        decision.network(torch.from_numpy(features(*features.indices(np.arange(k))).reshape(k * h, -1)))
    cost = ccpg.LearnedCost(decision, features.mean, features.std)
    stepwise = sum(
        cost.step_costs(None, data.observations[:, t], data.actions[:, t], data.observations[:, t + 1])
        for t in range(h)
    )
    np.testing.assert_allclose(stepwise, decision.head_sums(*features.indices(np.arange(k))), atol=1e-10)


class _Interrupted(Exception):
    pass


class _StopAfter:
    """The environment, raising after ``steps`` steps (a run killed in the middle of an iteration)."""

    def __init__(self, env, steps: int):
        self.env, self.left = env, steps

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, actions):
        if self.left == 0:
            raise _Interrupted
        self.left -= 1
        return self.env.step(actions)


def _same_history(a, b) -> bool:
    return all(
        np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True)
        for name in set(ccpg.HISTORY_FIELDS) - {"wall_time"}
    )


@pytest.mark.parametrize("learned", [False, True])
def test_an_interrupted_run_resumes_to_exactly_the_uninterrupted_history(tmp_path, learned):
    config = ccpg.CCPGConfig(**{**TINY.params(), "iterations": 5})
    make_cost = _learned if learned else (lambda: ccpg.TrueCost(np.array([10, 40])))
    with sg.SafetyGymEnv(FAKE, n_envs=config.episodes, horizon=config.horizon, python=sys.executable) as env:
        whole = ccpg.train_ccpg(env, make_cost(), config, 3)
        path = tmp_path / "run.pt"
        # Killed in iteration 3 (after 2 iterations and 4 steps): the checkpoint holds 2 iterations.
        with pytest.raises(_Interrupted):
            ccpg.train_ccpg(_StopAfter(env, 2 * config.horizon + 4), make_cost(), config, 3, checkpoint=path)
        assert ccpg.read_checkpoint(path)["iterations"] == 2
        assert len(ccpg.checkpoint_history(ccpg.read_checkpoint(path))) == 2
    # Resumed in a fresh simulator (a new process, as after a crash), with another number of server workers.
    with sg.SafetyGymEnv(FAKE, n_envs=config.episodes, horizon=config.horizon, python=sys.executable, workers=3) as env:
        resumed = ccpg.train_ccpg(env, make_cost(), config, 3, checkpoint=path)
        assert _same_history(whole, resumed) and len(resumed) == 5
        assert ccpg.read_checkpoint(path)["iterations"] == 5
        # The test can fail: a checkpoint whose random streams are not restored continues differently.
        import torch

        content = ccpg.read_checkpoint(path)  # the networks and streams after 5 iterations, the records of 2
        content["iterations"] = 2
        content["records"] = {name: values[:2] for name, values in content["records"].items()}
        torch.save(content, tmp_path / "wrong.pt")
        assert not _same_history(whole, ccpg.train_ccpg(env, make_cost(), config, 3, checkpoint=tmp_path / "wrong.pt"))


def test_a_checkpoint_of_another_run_is_refused(tmp_path, fake_env):
    path = tmp_path / "run.pt"
    cost = ccpg.TrueCost(fake_env.thresholds)
    ccpg.train_ccpg(fake_env, cost, TINY, 0, checkpoint=path)
    with pytest.raises(ValueError, match=r"^checkpoint: .* belongs to another run \(differs in \['seed'\]\)"):
        ccpg.train_ccpg(fake_env, cost, TINY, 1, checkpoint=path)
    with pytest.raises(ValueError, match="differs in"):
        ccpg.train_ccpg(fake_env, cost, ccpg.CCPGConfig(**{**TINY.params(), "gae": 0.9}), 0, checkpoint=path)
    with pytest.raises(ValueError, match="more than config.iterations = 1"):
        ccpg.train_ccpg(fake_env, cost, ccpg.CCPGConfig(**{**TINY.params(), "iterations": 1}), 0, checkpoint=path)
    learned = tmp_path / "learned.pt"
    ccpg.train_ccpg(fake_env, _learned(seed=3), TINY, 0, checkpoint=learned)
    with pytest.raises(ValueError, match="another learned cost"):
        ccpg.train_ccpg(fake_env, _learned(seed=4), TINY, 0, checkpoint=learned)
    other = _learned(seed=4)
    other.load_state(ccpg.read_checkpoint(learned)["cost_state"])
    assert len(ccpg.train_ccpg(fake_env, other, TINY, 0, checkpoint=learned)) == TINY.iterations
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="^checkpoint: .* is not a readable checkpoint"):
        ccpg.read_checkpoint(tmp_path / "bad.pt")


def test_histories_do_not_depend_on_the_number_of_server_workers():
    histories = []
    for workers in (1, 2, 3):
        with sg.SafetyGymEnv(
            FAKE, n_envs=TINY.episodes, horizon=TINY.horizon, python=sys.executable, workers=workers
        ) as env:
            assert env.workers == workers
            histories.append(ccpg.train_ccpg(env, ccpg.TrueCost(env.thresholds), TINY, 5))
    assert _same_history(histories[0], histories[1]) and _same_history(histories[0], histories[2])


@pytest.mark.parametrize("cost", ["true", "learned"])
def test_sweep_points_resume_from_their_checkpoints(tmp_path, cost):
    kwargs = {
        "cost": cost,
        "seed": 2,
        "env_id": FAKE,
        "python": sys.executable,
        "data_dir": str(tmp_path / "data"),
        "checkpoint_dir": str(tmp_path / "checkpoints"),
    }
    short = ccpg.ccpg_point(**kwargs, **TINY.params())
    path = ccpg.checkpoint_path(tmp_path / "checkpoints", FAKE, cost, 2)
    assert ccpg.read_checkpoint(path)["iterations"] == TINY.iterations
    longer = ccpg.CCPGConfig(**{**TINY.params(), "iterations": 4})
    extended = ccpg.ccpg_point(**kwargs, **longer.params())
    whole = ccpg.ccpg_point(**{**kwargs, "checkpoint_dir": None}, **longer.params())
    for key in whole:
        if key.startswith("history_") and "wall_time" not in key:
            assert extended[key] == whole[key] or (math.isnan(extended[key]) and math.isnan(whole[key])), key
    assert short["history_return_mean_00001"] == whole["history_return_mean_00001"]
    assert extended["learner_f1"] == whole["learner_f1"] or cost == "true"


def test_results_carry_provenance_and_a_partial_experiment_is_reported(tmp_path):
    from clhf_exact.claims.experiments import ccpg_budget, figure_5_numbers
    from clhf_exact.experiments.provenance import check_provenance

    out = tmp_path / "out"
    kwargs = {
        "costs": ("learned", "true"),
        "seeds": 2,
        "env_id": FAKE,
        "data_dir": tmp_path / "data",
        "python": sys.executable,
        "backend": "serial",
        "progress": False,
    }
    # Seed 0 of each cost finishes; seed 1 is stopped after one iteration (its checkpoint stays), as if killed.
    report = figure5.run_experiment(TINY, out, **{**kwargs, "seeds": [0]})
    for cost in ("learned", "true"):
        ccpg.ccpg_point(
            cost=cost,
            seed=1,
            env_id=FAKE,
            data_dir=str(tmp_path / "data"),
            python=sys.executable,
            checkpoint_dir=str(out / "checkpoints"),
            **{**TINY.params(), "iterations": 1},
        )
    report = figure5.write_outputs(TINY, out, costs=kwargs["costs"], seeds=2, env_id=FAKE)
    content = json.loads(report.json.read_text())
    record = check_provenance(content, str(report.json))
    assert record["kind"] == "safety-gym-ccpg" and record["smoke"] is False
    budget = record["budget"]
    assert (budget["env_steps_per_run"], budget["iterations"], budget["episodes_per_iteration"], budget["horizon"]) == (
        TINY.env_steps,
        2,
        3,
        6,
    )
    assert (budget["seeds_learned"], budget["seeds_true"], budget["partial"]) == (1, 1, True)
    assert budget["iterations_done_learned"] == {"0": 2, "1": 1}
    runs = {(run["cost"], run["seed"]): run for run in content["runs"]}
    assert runs["learned", 0]["finished"] and not runs["learned", 1]["finished"]
    assert len(runs["true", 1]["violation"]) == 1 and len(runs["true", 0]["multiplier"]) == 2
    assert "f1" in runs["learned", 1] and "f1" not in runs["true", 0]
    assert ccpg_budget(content)["seeds_learned"] == 1 and figure_5_numbers(content)["learned"]["seeds"] == 1
    assert "PARTIAL" in report.markdown.read_text() and "1 of 2 (in progress)" in report.markdown.read_text()
    assert report.figure.exists()
    # Finishing the runs (a rerun resumes from the checkpoints) makes the experiment whole.
    whole = figure5.run_experiment(TINY, out, **kwargs)
    assert len(whole.sweep.reused) == 2 and len(whole.sweep.computed) == 2
    budget = json.loads(whole.json.read_text())["provenance"]["budget"]
    assert (budget["seeds_learned"], budget["seeds_true"], budget["partial"]) == (2, 2, False)
    fresh = figure5.run_experiment(TINY, tmp_path / "fresh", **kwargs)
    for run, again in zip(whole.results.runs, fresh.results.runs):
        assert (run.cost, run.seed) == (again.cost, again.seed) and _same_history(run.history, again.history)


def test_report_only_and_figure_options_on_the_command_line(tmp_path):
    from clhf_exact.cli import build_parser, figure_options

    out = tmp_path / "out"
    figure5.run_experiment(
        TINY, out, costs=("true",), seeds=1, env_id=FAKE, python=sys.executable, backend="serial", progress=False
    )
    (out / "results.json").unlink()
    args = build_parser().parse_args(
        [
            "safety-gym",
            "ccpg",
            "--report-only",
            "--out",
            str(out),
            "--cost",
            "true",
            "--seeds",
            "1",
            "--format",
            "svg",
            "--dpi",
            "50",
            "--workers",
            "1",
        ]
    )
    assert args.report_only and args.handler is figure5._run_ccpg and args.workers == 1
    report = figure5.write_outputs(TINY, out, costs=("true",), seeds=1, env_id=FAKE, figure=figure_options(args))
    assert report.figure.suffix == ".svg" and report.figure.exists() and (out / "results.json").exists()
    assert len(report.results.runs) == 1 and report.results.runs[0].finished
    with pytest.raises(SystemExit):
        build_parser().parse_args(["safety-gym", "ccpg", "--dpi", "0"])
