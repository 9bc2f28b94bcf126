"""The Section 6 experiment rows decide only from runs with provenance whose budget meets the row's minimum.

Result files are written here in the experiments' real layout, with provenance made by
:func:`clhf_exact.experiments.provenance.provenance`; each row's evidence is perturbed and the verdict must follow.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from _paths import REPO_ROOT

from clhf_exact.claims import CLAIMS, CheckConfig, evidence, experiments
from clhf_exact.claims.report import PERTURBATION_TESTS
from clhf_exact.experiments.provenance import provenance


@pytest.fixture
def no_shipped(monkeypatch, tmp_path):
    """Shipped evidence read from an empty folder (or one the test fills)."""
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    monkeypatch.setattr(evidence, "SHIPPED_DIR", shipped)
    return shipped


def _write(path: Path, content: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(content, allow_nan=False))
    return path


def _row(
    method: str,
    compliant: int,
    violation: float,
    *,
    steps: int = 50_000,
    f1: float = 0.95,
    ret: float = 27.0,
    gap: float = 0.07,
    seeds: int = 5,
) -> dict:
    return {
        "variant": "binding",
        "method": method,
        "steps": 0 if method == "ccpg-tc" else steps,
        "seeds": seeds,
        "compliant": compliant,
        "violation_mean": violation,
        "violation_se": 0.005,
        "exact_f1_mean": f1,
        "return_mean": ret,
        "return_se": 0.1,
        "gap_mean": gap,
        "gap_se": 0.01,
    }


def _summary(
    rows: list[dict],
    *,
    smoke: bool = False,
    horizon: int = 50,
    optimizer: str = "sampled",
    seeds: int = 5,
    created: str | None = None,
) -> dict:
    budget = {
        "horizon": horizon,
        "iterations": 200,
        "optimizer": optimizer,
        "min_seeds": seeds,
        "max_steps": max(row["steps"] for row in rows),
        "steps": sorted({row["steps"] for row in rows}),
        "methods": sorted({row["method"] for row in rows}),
        "variants": ["binding"],
        "points": 15,
    }
    record = provenance("frozenlake", {"config": {"optimizer": optimizer, "horizon": horizon}}, budget, smoke=smoke)
    if created is not None:
        record["created"] = created
    return {"provenance": record, "optimizer": optimizer, "rows": rows}


TC = _row("ccpg-tc", 5, 0.094)
ICRL = _row("icrl", 5, 0.05, ret=20.0)


def _figures_3_4(folder: Path) -> str:
    return experiments.run_figures_3_4(CheckConfig(results=(folder,))).verdict


def test_nothing_saved_is_not_checked_with_the_command_to_run(no_shipped, tmp_path):
    for run, command in (
        (experiments.run_figures_3_4, "clhf-exact frozenlake"),
        (experiments.run_figure_5, "clhf-exact safety-gym ccpg"),
        (experiments.run_figure_6, "clhf-exact safety-gym run"),
    ):
        result = run(CheckConfig(results=(tmp_path / "empty",)))
        assert result.verdict == "not-checked" and command in result.evidence


def test_figures_3_4_row_reads_the_saved_summary(no_shipped, tmp_path):
    path = tmp_path / "runs" / "summary_sampled.json"
    _write(path, _summary([TC, _row("ccpg-pc", 0, 0.15)]))
    assert _figures_3_4(path.parent) == "refuted"
    _write(path, _summary([TC, _row("ccpg-pc", 3, 0.091)]))
    assert _figures_3_4(path.parent) == "inconclusive"  # no ICRL row: "outperforms ICRL" unanswered
    _write(path, _summary([TC, _row("ccpg-pc", 5, 0.09), ICRL]))
    assert _figures_3_4(path.parent) == "confirmed"
    _write(path, _summary([TC, _row("ccpg-pc", 5, 0.09), dict(ICRL, return_mean=30.0)]))
    assert _figures_3_4(path.parent) == "inconclusive"
    _write(path, _summary([TC, _row("ccpg-pc", 5, 0.09, gap=0.3), ICRL]))
    assert _figures_3_4(path.parent) == "inconclusive"  # too far from the exact optimum
    _write(path, _summary([TC, _row("ccpg-pc", 5, 0.09, f1=0.6), ICRL]))
    assert _figures_3_4(path.parent) == "inconclusive"  # the constraint is not recovered


def test_a_smoke_run_is_listed_and_never_decides(no_shipped, tmp_path):
    folder = tmp_path / "clhf-exact-frozenlake"
    _write(folder / "summary_exact.json", _summary([TC, _row("ccpg-pc", 0, 0.5, steps=200)], smoke=True, horizon=10))
    result = experiments.run_figures_3_4(CheckConfig(results=(folder,)))
    assert result.verdict == "not-checked"
    assert "smoke run, not evidence" in result.details
    # A smoke run at the full budget still decides nothing.
    _write(folder / "summary_exact.json", _summary([TC, _row("ccpg-pc", 0, 0.5)], smoke=True))
    assert _figures_3_4(folder) == "not-checked"


def test_the_working_folder_is_read_only_when_no_results_are_given_and_the_row_says_so(
    no_shipped, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / experiments.FROZEN_LAKE_DIR / "summary_sampled.json", _summary([TC, _row("ccpg-pc", 0, 0.15)]))
    default = experiments.run_figures_3_4(CheckConfig())
    assert default.verdict == "refuted" and "working folder" in default.details
    assert experiments.run_figures_3_4(CheckConfig(results=(tmp_path / "elsewhere",))).verdict == "not-checked"


def test_a_run_below_the_minimum_is_inconclusive_and_states_its_budget(no_shipped, tmp_path):
    path = _write(tmp_path / "runs" / "summary_exact.json", _summary([TC, _row("ccpg-pc", 0, 0.15)], seeds=2))
    result = experiments.run_figures_3_4(CheckConfig(results=(path.parent,)))
    assert result.verdict == "inconclusive" and "min_seeds 2 < 5" in result.evidence


def test_files_without_provenance_or_edited_are_not_evidence(no_shipped, tmp_path):
    folder = tmp_path / "runs"
    _write(folder / "summary_exact.json", {"rows": [TC, _row("ccpg-pc", 0, 0.15)]})
    result = experiments.run_figures_3_4(CheckConfig(results=(folder,)))
    assert result.verdict == "not-checked" and "provenance" in result.details
    edited = _summary([TC, _row("ccpg-pc", 0, 0.15)])
    edited["provenance"]["config"]["horizon"] = 49
    _write(folder / "summary_exact.json", edited)
    result = experiments.run_figures_3_4(CheckConfig(results=(folder,)))
    assert result.verdict == "not-checked" and "was edited" in result.details
    (folder / "summary_exact.json").write_text('{"provenance": NaN}')
    assert "not strict JSON" in experiments.run_figures_3_4(CheckConfig(results=(folder,))).details


def test_a_users_run_overrides_the_shipped_one_and_both_are_shown(no_shipped, tmp_path):
    _write(no_shipped / "frozenlake_sampled.json", _summary([TC, _row("ccpg-pc", 5, 0.09), ICRL]))
    assert experiments.run_figures_3_4(CheckConfig(results=())).verdict == "confirmed"
    user = _write(tmp_path / "mine" / "summary_sampled.json", _summary([TC, _row("ccpg-pc", 0, 0.2)]))
    result = experiments.run_figures_3_4(CheckConfig(results=(user.parent,)))
    assert result.verdict == "refuted"
    assert "disagrees" in result.details and "shipped:frozenlake_sampled.json" in result.details
    assert result.numbers["provenance"]["decided_by"] == str(user)


def test_among_shipped_runs_the_sampled_ccpg_decides(no_shipped):
    _write(no_shipped / "frozenlake_exact.json", _summary([TC, _row("ccpg-pc", 0, 0.15)], optimizer="exact"))
    _write(no_shipped / "frozenlake_sampled.json", _summary([TC, _row("ccpg-pc", 5, 0.09), ICRL]))
    result = experiments.run_figures_3_4(CheckConfig(results=()))
    assert result.verdict == "confirmed" and "exact CCPG" in result.details  # the exact twin shown beside it


# ----------------------------------------------------------------------------------------------------------------
# Figure 5


def _ccpg(
    violation_end: float,
    *,
    lam_end: float = 5.0,
    lam_settled: bool = True,
    f1: float = 0.95,
    iterations: int = 500,
    seeds: int = 3,
    env_steps: int = 1_600_000,
    smoke: bool = False,
) -> dict:
    rng = np.random.default_rng(0)
    runs = []
    for cost in ("learned", "true"):
        for seed in range(seeds):
            t = np.linspace(0, 1, iterations)
            multiplier = lam_end * (np.minimum(t / 0.5, 1.0) if lam_settled else t**2)
            violation = 0.3 + (violation_end - 0.3) * np.minimum(t / 0.5, 1.0) + rng.normal(0, 0.01, iterations)
            runs.append(
                {
                    "cost": cost,
                    "seed": seed,
                    "finished": True,
                    "violation": violation.tolist(),
                    "multiplier": multiplier.tolist(),
                    "return": (t * 2).tolist(),
                    **({"f1": np.full(iterations, f1).tolist()} if cost == "learned" else {}),
                }
            )
    budget = {
        "env_id": experiments.GOAL1,
        "horizon": 200,
        "env_steps_per_run": env_steps,
        "iterations": iterations,
        "episodes_per_iteration": 16,
    }
    return {"provenance": provenance("safety-gym-ccpg", {"iterations": iterations}, budget, smoke=smoke), "runs": runs}


def test_figure_5_row_reads_the_saved_run(no_shipped, tmp_path):
    path = tmp_path / "ccpg" / "results.json"

    def verdict(**kwargs) -> str:
        _write(path, _ccpg(**kwargs))
        return experiments.run_figure_5(CheckConfig(results=(path.parent,))).verdict

    assert verdict(violation_end=0.3) == "refuted"  # λ settled, violation far above δ
    assert verdict(violation_end=0.3, lam_settled=False) == "inconclusive"  # λ still rising
    assert verdict(violation_end=0.09) == "confirmed"
    assert verdict(violation_end=0.09, f1=0.5) == "inconclusive"  # constraint met, cost not accurate
    assert verdict(violation_end=0.3, env_steps=64_000) == "inconclusive"  # below the paper-read budget
    assert verdict(violation_end=0.3, smoke=True) == "not-checked"


def test_figure_5_numbers_state_the_budget(no_shipped, tmp_path):
    path = _write(tmp_path / "ccpg" / "results.json", _ccpg(violation_end=0.3))
    result = experiments.run_figure_5(CheckConfig(results=(path.parent,)))
    assert result.numbers["env_steps_per_run"] == 1_600_000 and result.numbers["seeds"] == {"learned": 3, "true": 3}


def test_lambda_convergence_is_the_stated_rule():
    assert experiments.lambda_converged([0.0] * 40)
    assert experiments.lambda_converged(list(np.linspace(0, 5, 50)) + [5.0] * 50)
    assert not experiments.lambda_converged(np.linspace(0, 5, 100))
    assert not experiments.lambda_converged([1.0])


# ----------------------------------------------------------------------------------------------------------------
# Figure 6


def _learner(differences, *, seeds: int = 10, train_steps: int = 23_000, base: float = 0.6) -> dict:
    runs = []
    for seed in range(seeds):
        runs += [
            {"env_id": experiments.GOAL2, "train_steps": train_steps, "seed": seed, "heads": 1, "f1": base},
            {
                "env_id": experiments.GOAL2,
                "train_steps": train_steps,
                "seed": seed,
                "heads": 2,
                "f1": base + differences[seed % len(differences)],
            },
        ]
    budget = {
        "horizon": 200,
        "environments": {
            experiments.GOAL2: {"train_steps": train_steps, "seeds": seeds, "heads": [1, 2], "pool_trajectories": 700}
        },
    }
    return {"provenance": provenance("safety-gym-learner", {"seeds": seeds}, budget, smoke=False), "runs": runs}


def test_figure_6_row_reads_the_saved_learner(no_shipped, tmp_path):
    path = tmp_path / "learner" / "results.json"
    for differences, verdict in (
        ([0.03, 0.05, 0.04], "confirmed"),
        ([-0.03, -0.05, -0.04], "refuted"),
        ([0.05, -0.04, 0.01, -0.02], "inconclusive"),
    ):
        _write(path, _learner(differences))
        result = experiments.run_figure_6(CheckConfig(results=(path.parent,)))
        assert result.verdict == verdict, (differences, result.evidence)
        assert result.numbers["seeds"] == 10
    _write(path, _learner([0.03, 0.05, 0.04], seeds=5))
    assert experiments.run_figure_6(CheckConfig(results=(path.parent,))).verdict == "inconclusive"  # 5 < 10 seeds


def test_paired_difference_interval_and_test():
    pairs = np.array([[0.6, 0.65], [0.5, 0.52], [0.7, 0.74], [0.55, 0.6]])
    result = experiments.paired_difference(pairs)
    assert result["difference_mean"] == pytest.approx(0.04)
    assert result["low"] < 0.04 < result["high"] and result["seeds"] == 4
    assert 0 < result["wilcoxon_p"] <= 1


def test_every_row_has_a_perturbation_test_that_exists():
    assert {claim for claim, _, _ in CLAIMS} == {claim for claim, _, _ in PERTURBATION_TESTS}
    for _, test, _ in PERTURBATION_TESTS:
        file, _, name = test.partition("::")
        text = (REPO_ROOT / file).read_text()
        assert re.search(rf"^def {re.escape(name)}\(", text, re.MULTILINE), test


def test_figure_6_reads_trajectory_counts_and_the_papers_size_decides(no_shipped, tmp_path):
    small = _learner([0.03, 0.05, 0.04])
    for run in small["runs"]:
        run["train_trajectories"] = run.pop("train_steps") // 200
    large = _learner([-0.03, -0.05, -0.04], train_steps=100_000)
    large["provenance"]["created"] = "2999-01-01T00:00:00+00:00"  # newer, but not the paper's size
    _write(no_shipped / "figure6_goal2_23000.json", small)
    _write(no_shipped / "figure6_goal2_100000.json", large)
    result = experiments.run_figure_6(CheckConfig(results=()))
    assert result.verdict == "confirmed"
    assert "100,000 steps" in result.evidence and "→ refuted" in result.evidence
    assert set(result.numbers["paired"]) == {"23000", "100000"}
