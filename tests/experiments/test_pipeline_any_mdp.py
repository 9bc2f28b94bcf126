"""Section 6.1's pipeline on any finite MDP (clhf_exact.experiments.pipeline / plan): Gymnasium's FrozenLake-v1 8×8
with costs of our own, through the same run_experiment as the paper's lake."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.experiments.pipeline import ExperimentConfig, Problem, demonstrator, point_curve, reference
from clhf_exact.experiments.plan import ExperimentPlan, run_experiment
from clhf_exact.solvers.optimal import solve_chance_constrained
from clhf_exact.sweeps import load_sweep

gymnasium = pytest.importorskip("gymnasium")

HORIZON = 16
CONFIG = ExperimentConfig.quick(horizon=HORIZON, iterations=10, epochs=10, heldout_trajectories=50)


def _lake_8x8(cost: float = 1.0) -> Problem:
    """FrozenLake-v1 8×8 (slippery) at H = 16; cost ``cost`` for each step into a frozen cell next to a hole, at most
    one such step allowed (θ = 1 in units of ``cost``), δ = 0.1."""
    from clhf_exact.envs import gymnasium_mdp

    env = gymnasium.make("FrozenLake-v1", map_name="8x8")
    mapped = gymnasium_mdp(env, horizon=HORIZON)
    desc = env.unwrapped.desc.astype(str)
    rows, cols = desc.shape
    holes = {(r, c) for r in range(rows) for c in range(cols) if desc[r, c] == "H"}
    near = [
        r * cols + c
        for r in range(rows)
        for c in range(cols)
        if desc[r, c] == "F" and any((r + dr, c + dc) in holes for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)))
    ]
    costs = mapped.costs([mapped.entering(near, cost)], thresholds=[cost])
    return Problem("lake8x8", mapped.mdp, costs, 0.1)


@pytest.fixture(scope="module")
def gym_run(tmp_path_factory):
    problem = _lake_8x8()
    plan = ExperimentPlan(
        problems=(problem,), seeds=1, steps=(20 * HORIZON,), methods=("ccpg-tc", "ccpg-pc"), config=CONFIG
    )
    out = tmp_path_factory.mktemp("lake8x8")
    return problem, plan, out, run_experiment(plan, out, backend="serial", progress=False)


def test_pipeline_runs_on_gymnasium_frozen_lake_8x8_with_user_costs(gym_run):
    problem, plan, out, report = gym_run
    assert plan.variants == () and plan.labels == ("lake8x8",)
    assert problem.mdp.n_states >= 64 and problem.mdp.horizon == HORIZON
    assert report.sweep.ok and len(report.sweep.computed) == 2
    for name in ("figure3_lake8x8_exact.png", "figure4_lake8x8_exact.png"):
        assert (out / "figures" / name).stat().st_size > 10_000
    summary = json.loads((out / "summary_exact.json").read_text())
    optimum = solve_chance_constrained(problem.mdp, problem.costs, problem.delta, solver="DUAL").value
    assert summary["references"]["lake8x8"]["optimum"] == pytest.approx(optimum)
    assert summary["plan"]["problems"][0]["fingerprint"] == problem.fingerprint
    rows = {(row["method"], row["steps"]): row for row in summary["rows"]}
    assert set(rows) == {("ccpg-tc", 0), ("ccpg-pc", 20 * HORIZON)}
    assert all(row["problem"] == "lake8x8" for row in rows.values())
    assert rows[("ccpg-tc", 0)]["return_mean"] <= optimum + 1e-9
    assert "Problem `lake8x8`" in (out / "summary_exact.md").read_text()


def test_points_are_evaluated_exactly_under_the_user_costs(gym_run):
    problem, _, out, _ = gym_run
    sweep = load_sweep(out)
    by_method = {point["method"]: (point, result) for point, result in zip(sweep.points, sweep.results)}
    point, result = by_method["ccpg-pc"]
    assert point["problem"] == "lake8x8" and point["fingerprint"] == problem.fingerprint
    assert result["trajectories"] == 20
    demo = demonstrator(problem.mdp, CONFIG, 0, problem.delta)
    assert result["demonstrator_violation"] == pytest.approx(
        violation_probability(problem.mdp, demo.policy, problem.costs), abs=1e-12
    )
    curve = point_curve(result)
    assert len(curve["true_violation"]) == len(curve["iteration"]) == CONFIG.iterations + 1
    assert np.min(np.abs(curve["true_violation"] - result["violation"])) <= 1e-12
    _, tc = by_method["ccpg-tc"]
    assert tc["optimum"] == pytest.approx(reference(problem).optimum)
    assert 0 <= tc["violation"] <= 1


def test_a_rerun_resumes_and_changed_costs_are_recomputed(gym_run):
    problem, plan, out, _ = gym_run
    again = run_experiment(plan, out, backend="serial", progress=False)
    assert again.sweep.computed == () and len(again.sweep.reused) == 2
    changed = ExperimentPlan(
        problems=(_lake_8x8(cost=0.5),), seeds=1, steps=plan.steps, methods=("ccpg-tc",), config=CONFIG
    )
    assert changed.points()[0]["fingerprint"] != problem.fingerprint
    assert not plan.matches(changed.points()[0])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"problems": ("lake8x8",)}, "problems: expected Problem objects"),
        ({"config": ExperimentConfig.quick()}, "problems: expected MDPs of horizon config.horizon = 10"),
    ],
)
def test_plan_refuses_bad_problems(kwargs, message):
    settings = {"problems": (_lake_8x8(),), "seeds": 1, "steps": (20 * HORIZON,), "config": CONFIG, **kwargs}
    with pytest.raises((TypeError, ValueError), match=f"^{message}"):
        ExperimentPlan(**settings)


def test_problem_checks_its_parts():
    problem = _lake_8x8()
    with pytest.raises(ValueError, match="^name: expected"):
        Problem("no spaces", problem.mdp, problem.costs, 0.1)
    with pytest.raises(ValueError, match="^delta: expected"):
        Problem("x", problem.mdp, problem.costs, 1.5)
    with pytest.raises(TypeError, match="^costs: expected a clhf_exact.Costs"):
        Problem("x", problem.mdp, problem.costs.values, 0.1)
