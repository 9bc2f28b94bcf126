"""The FrozenLake experiment of Section 6.1 (clhf_exact.experiments.frozen_lake, `clhf-exact frozenlake`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clhf_exact import cli
from clhf_exact.experiments.frozen_lake import frozen_lake_point, lake_problem
from clhf_exact.experiments.pipeline import (
    ExperimentConfig,
    LearnedConstraint,
    constraint_metrics,
    demonstrations,
    demonstrator,
    evaluate_outcome,
    optimise,
    point_curve,
    reference,
)
from clhf_exact.experiments.plan import ExperimentPlan, run_experiment
from clhf_exact.experiments.reporting import moving_average
from clhf_exact.learning.decision import TabularDecisionFunction
from clhf_exact.learning.feedback import sample_trajectories
from clhf_exact.learning.metrics import exact_metrics
from clhf_exact.policy import MarkovPolicy
from clhf_exact.sweeps import load_sweep

QUICK = ExperimentConfig.quick()
#: The test's tiny run: binding variant, TC and PC, 2 seeds × 2 sizes (H = 10, so 10 and 20 trajectories).
ARGUMENTS = [
    "frozenlake",
    "--quick",
    "--variant",
    "binding",
    "--methods",
    "ccpg-tc,ccpg-pc",
    "--seeds",
    "2",
    "--steps",
    "100,200",
    "--optimizer",
    "exact",
    "--backend",
    "serial",
    "--no-progress",
]


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("frozenlake")
    code = cli.main(ARGUMENTS + ["--out", str(out)])
    return code, out


def _binding():
    lake = lake_problem("binding", QUICK.horizon)
    known = reference(lake)
    return lake, known.optimum, known.unconstrained


def test_quick_cli_run_writes_figures_and_summary(quick_run, capsys):
    code, out = quick_run
    assert code == 0
    for name in ("figure3_binding_exact.png", "figure4_binding_exact.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
    summary = json.loads((out / "summary_exact.json").read_text())
    rows = {(row["method"], row["steps"]): row for row in summary["rows"]}
    assert set(rows) == {("ccpg-tc", 0), ("ccpg-pc", 100), ("ccpg-pc", 200)}
    assert all(row["seeds"] == 2 for row in rows.values())
    lake, optimum, _ = _binding()
    assert summary["references"]["binding"]["optimum"] == pytest.approx(optimum)
    # The exact twin does not depend on the seed: TC's standard error over seeds is exactly 0.
    assert rows[("ccpg-tc", 0)]["return_se"] == 0.0
    assert rows[("ccpg-tc", 0)]["return_mean"] <= optimum + 1e-9
    assert rows[("ccpg-pc", 200)]["trajectories"] == 20
    markdown = (out / "summary_exact.md").read_text()
    assert "Variant `binding`" in markdown and "CCPG w/ PC" in markdown and "exact twin" in markdown


def test_the_summary_carries_provenance_and_a_smoke_run_never_decides_the_figure_3_4_row(quick_run, monkeypatch):
    from clhf_exact.claims import CheckConfig, evidence, experiments
    from clhf_exact.experiments.provenance import check_provenance

    _, out = quick_run
    summary = json.loads((out / "summary_exact.json").read_text(), parse_constant=lambda name: 1 / 0)
    record = check_provenance(summary, "summary_exact.json")
    assert record["kind"] == "frozenlake" and record["smoke"] is True and record["budget"]["horizon"] == 10
    assert record["budget"]["min_seeds"] == 2 and record["budget"]["max_steps"] == 200
    assert {curve["method"] for curve in summary["curves"]} == {"ccpg-tc", "ccpg-pc"} and len(summary["curves"]) == 6
    with_smoke = experiments.run_figures_3_4(CheckConfig(results=(out,)))
    without = experiments.run_figures_3_4(CheckConfig(results=()))
    assert with_smoke.verdict == without.verdict
    assert f"{out / 'summary_exact.json'}: smoke run, not evidence" in with_smoke.details
    monkeypatch.setattr(evidence, "SHIPPED_DIR", out / "nothing-shipped")
    assert experiments.run_figures_3_4(CheckConfig(results=(out,))).verdict == "not-checked"


def test_saved_points_reload_with_their_learning_curves(quick_run):
    _, out = quick_run
    sweep = load_sweep(out)
    assert len(sweep.points) == 2 * (1 + 2) and sweep.ok
    for point, result in zip(sweep.points, sweep.results):
        curve = point_curve(result)
        assert len(curve["iteration"]) == len(curve["return"]) == QUICK.iterations + 1
        assert np.all((curve["violation"] >= 0) & (curve["violation"] <= 1))
        if point["method"] == "ccpg-tc":
            np.testing.assert_array_equal(curve["true_violation"], curve["violation"])
        else:
            assert 0 <= result["exact_f1"] <= 1 and result["trajectories"] == point["steps"] // QUICK.horizon
            # PC records each iterate's violation under the true costs; the selected iterate's is the reported one.
            assert len(curve["true_violation"]) == len(curve["iteration"])
            assert np.min(np.abs(curve["true_violation"] - result["violation"])) <= 1e-12


def test_rerun_resumes_and_computes_nothing(quick_run):
    _, out = quick_run
    plan = ExperimentPlan.quick(variants=("binding",), methods=("ccpg-tc", "ccpg-pc"), steps=(100, 200))
    report = run_experiment(plan, out, backend="serial", progress=False)
    assert report.sweep.computed == () and len(report.sweep.reused) == 6
    assert (out / "figures" / "figure3_binding_exact.png").exists()
    # A run on fewer sizes reuses its points, and the figures still cover every saved point of the configuration.
    smaller = run_experiment(
        ExperimentPlan.quick(variants=("binding",), methods=("ccpg-pc",), steps=(100,)),
        out,
        backend="serial",
        progress=False,
    )
    assert smaller.sweep.computed == () and len(smaller.sweep.reused) == 2
    assert {(row["method"], row["steps"]) for row in smaller.rows} == {("ccpg-pc", 100), ("ccpg-pc", 200)}


def test_points_carry_only_the_fields_their_method_reads():
    other = ExperimentConfig.quick(icrl_iterations=7, learner="tabular")
    assert other.params("ccpg-tc") == QUICK.params("ccpg-tc")
    assert other.params("ccpg-pc") != QUICK.params("ccpg-pc") and "icrl_iterations" not in other.params("ccpg-pc")
    assert other.params("icrl")["icrl_iterations"] == 7 and "learner" not in other.params("icrl")
    assert ExperimentPlan.quick().matches(ExperimentPlan.quick(seeds=3).points()[-1])
    assert not ExperimentPlan.quick().matches(ExperimentPlan.quick(config=other).points()[-1])


def test_a_learned_constraint_is_judged_by_the_true_costs():
    # A deliberately wrong constraint: ĉ = −1 everywhere, so no trajectory "violates" under it.
    lake, optimum, _ = _binding()
    mdp = lake.mdp
    wrong = LearnedConstraint.from_decision(TabularDecisionFunction(-np.ones((1, 25, 5, 25))), QUICK.denominator)
    outcome = optimise(mdp, wrong.costs, lake.delta, QUICK, seed=0)
    numbers = evaluate_outcome(lake, outcome, optimum)
    assert numbers["optimised_violation"] == 0.0
    # The policy maximises the return unconstrained, so it violates the true constraint; the reported violation is
    # the exact one under the true costs, checked against a Monte Carlo estimate from the policy's own rollouts.
    rollouts = sample_trajectories(mdp, outcome.policy, 20_000, np.random.default_rng(0))
    sample = lake.costs.violates(rollouts.states, rollouts.actions)
    assert abs(numbers["violation"] - sample.mean()) <= 5 * sample.std() / np.sqrt(len(sample))
    assert numbers["violation"] > lake.delta and not numbers["compliant"]


def test_constraint_metrics_are_exact_metrics_of_the_rounded_decision():
    lake, _, _ = _binding()
    mdp = lake.mdp
    rng = np.random.default_rng(3)
    decision = TabularDecisionFunction(rng.uniform(-1, 1, (1, 25, 5, 25)))
    learned = LearnedConstraint.from_decision(decision, 4)
    policy = MarkovPolicy.uniform(mdp)
    heldout = demonstrations(lake, policy, 50 * QUICK.horizon, seed=1)
    numbers = constraint_metrics(lake, learned, policy, heldout)
    reference = exact_metrics(mdp, policy, decision, lake.costs, denominator=4)
    assert numbers["exact_f1"] == pytest.approx(reference.f1, abs=1e-12)
    assert numbers["exact_recall"] == pytest.approx(reference.recall, abs=1e-12)
    predicted = learned.costs.violates(heldout.states, heldout.actions)
    actual = heldout.labels == 1
    assert numbers["heldout_recall"] == pytest.approx((predicted & actual).sum() / actual.sum())


def test_demonstrations_are_nested_and_labelled_by_the_true_costs():
    lake, _, _ = _binding()
    policy = demonstrator(lake.mdp, QUICK, seed=0, delta=lake.delta).policy
    small = demonstrations(lake, policy, 7 * QUICK.horizon, seed=5)
    large = demonstrations(lake, policy, 23 * QUICK.horizon, seed=5)
    assert len(small) == 7 and len(large) == 23
    np.testing.assert_array_equal(large.states[:7], small.states)
    np.testing.assert_array_equal(large.labels, np.where(lake.costs.violates(large.states, large.actions), 1, -1))
    other = demonstrations(lake, policy, 7 * QUICK.horizon, seed=6)
    assert not np.array_equal(other.states, small.states)


def test_soft_optimal_demonstrator_mixes_the_optimum_with_uniform():
    lake, _, _ = _binding()
    policy = demonstrator(lake.mdp, QUICK, seed=0, delta=lake.delta).policy.probs
    assert policy.min() == pytest.approx(QUICK.exploration / 5)
    assert np.allclose(policy.max(axis=2), 1 - QUICK.exploration + QUICK.exploration / 5)


def test_ppo_demonstrator_is_a_markov_policy():
    lake, _, _ = _binding()
    config = ExperimentConfig.quick(demonstrator="ppo", ppo_iterations=2, ppo_batch_episodes=8, eval_every=1)
    result = demonstrator(lake.mdp, config, seed=0, delta=lake.delta)
    assert result.kind == "ppo" and result.policy.probs.shape == (QUICK.horizon, 25, 5)
    assert 0 <= result.value <= QUICK.horizon


def test_icrl_point_reports_its_alternations():
    numbers = frozen_lake_point(
        variant="binding", seed=0, steps=100, method="icrl", **ExperimentConfig.quick(icrl_iterations=2).params()
    )
    curve = point_curve(numbers)
    assert len(curve["iteration"]) == len(curve["true_violation"]) == 3
    assert numbers["violation"] == pytest.approx(curve["true_violation"][-1], abs=1e-12)
    assert 0 <= numbers["exact_recall"] <= 1


def test_moving_average_is_trailing():
    np.testing.assert_allclose(moving_average([1, 2, 3, 4, 5, 6, 7], 5), [1, 1.5, 2, 2.5, 3, 4, 5])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"steps": (105,)}, "steps"),
        ({"steps": ()}, "steps"),
        ({"methods": ("ccpg-tc", "dqn")}, "methods"),
        ({"variants": ("slippery",)}, "variants"),
        ({"seeds": 0}, "seeds"),
    ],
)
def test_plan_errors_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}: expected"):
        ExperimentPlan.quick(**kwargs)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"optimizer": "adam"}, "optimizer"),
        ({"denominator": 0}, "denominator"),
        ({"exploration": 1.5}, "exploration"),
        ({"learner": "forest"}, "learner"),
    ],
)
def test_config_errors_name_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}: expected"):
        ExperimentConfig(**kwargs)


def test_true_cost_points_take_no_demonstrations():
    with pytest.raises(ValueError, match="^steps: expected 0"):
        frozen_lake_point(variant="binding", seed=0, steps=100, method="ccpg-tc", **QUICK.params())


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--steps", "abc"], "--steps: expected comma-separated integers, got 'abc'"),
        (["--steps", "105"], "steps: expected positive multiples of the horizon H = 10"),
        (["--methods", "ccpg-tc,foo"], "methods: expected one of"),
        (["--backend", "serial", "--n-jobs", "2"], "n_jobs: expected None with backend 'serial'"),
        (["--seeds", "0"], "seeds: expected an integer >= 1, got 0"),
    ],
)
def test_cli_argument_errors(arguments, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["frozenlake", "--quick", "--out", str(tmp_path), *arguments])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "points").exists()


def test_sampled_optimizer_point_is_evaluated_exactly():
    config = ExperimentConfig.quick(optimizer="sampled", iterations=4, eval_every=2)
    numbers = frozen_lake_point(variant="binding", seed=0, steps=100, method="ccpg-pc", **config.params())
    curve = point_curve(numbers)
    np.testing.assert_array_equal(curve["iteration"], [0, 2, 4])
    assert len(curve["true_violation"]) == 3
    assert 0 <= numbers["violation"] <= 1 and 0 <= numbers["optimised_violation"] <= 1
    assert numbers["selected_iteration"] in (0, 2, 4)
