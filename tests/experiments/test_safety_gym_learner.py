"""The cost learner experiment's bookkeeping (`clhf-exact safety-gym run`): the paired F1 difference of Figure 6, the
per-seed table, the training sets' overlap, the budget and the provenance of ``results.json``.

No simulator needed: the statistics run on synthetic numbers, and the end-to-end run uses the stand-in environment
``clhf-fake-v0`` of the server under this interpreter.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import numpy as np
import pytest

from clhf_exact.envs import _safety_gym_server as protocol
from clhf_exact.experiments import safety_gym as experiment
from clhf_exact.experiments.provenance import check_provenance
from clhf_exact.figures import FigureOptions

pytestmark = pytest.mark.integration

FAKE = protocol.FAKE_ENV_ID


def test_paired_difference_by_hand():
    first = np.array([0.50, 0.60, 0.70, 0.55])
    second = np.array([0.60, 0.62, 0.75, 0.50])
    d = experiment.paired_difference(first, second)
    diffs = second - first  # 0.10, 0.02, 0.05, -0.05
    sd = math.sqrt(sum((x - 0.03) ** 2 for x in diffs) / 3)
    t_975_3 = 3.182446305284263  # Student t, 3 degrees of freedom, 97.5% quantile
    assert d["n"] == 4 and d["mean"] == pytest.approx(0.03) and d["sd"] == pytest.approx(sd)
    assert d["se"] == pytest.approx(sd / 2)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((0.03 - t_975_3 * sd / 2, 0.03 + t_975_3 * sd / 2))
    assert (d["positive"], d["negative"], d["zero"]) == (3, 1, 0)
    assert d["sign_test_p"] == pytest.approx(10 / 16)  # two-sided binomial, 3 of 4: 2·(4 + 1)/16
    # Signed ranks of |d| = 0.10, 0.02, 0.05, 0.05: the negative one shares rank 2.5, so W- = 2.5 (exact p > 0.5).
    assert 0.5 <= d["wilcoxon_p"] <= 1.0
    assert d["values"] == pytest.approx(diffs.tolist())
    swapped = experiment.paired_difference(second, first)
    assert swapped["mean"] == pytest.approx(-0.03) and swapped["ci_high"] == pytest.approx(-d["ci_low"])
    assert swapped["wilcoxon_p"] == pytest.approx(d["wilcoxon_p"])


def test_paired_difference_detects_a_consistent_improvement_and_drops_missing_pairs():
    rng = np.random.default_rng(0)
    first = rng.uniform(0.4, 0.7, size=12)
    better = experiment.paired_difference(first, first + 0.05 + rng.normal(0, 0.01, size=12))
    assert better["ci_low"] > 0 and better["wilcoxon_p"] < 0.01 and better["sign_test_p"] < 0.01
    unrelated = experiment.paired_difference(first, rng.permutation(first))
    assert unrelated["ci_low"] < 0 < unrelated["ci_high"]
    gaps = experiment.paired_difference([0.5, math.nan, 0.7, 0.6], [0.6, 0.9, math.nan, 0.8])
    assert gaps["n"] == 2 and gaps["mean"] == pytest.approx(0.15)
    tied = experiment.paired_difference([0.5, 0.6], [0.5, 0.6])
    assert tied["zero"] == 2 and math.isnan(tied["wilcoxon_p"]) and math.isnan(tied["t_p"]) and tied["se"] == 0
    with pytest.raises(ValueError, match="same length"):
        experiment.paired_difference([0.5, 0.6], [0.5])
    with pytest.raises(ValueError, match="confidence"):
        experiment.paired_difference([0.5, 0.6], [0.5, 0.7], confidence=95)


def test_per_seed_table_pairs_the_seeds():
    runs = [
        {
            "env_id": "g2",
            "seed": s,
            "heads": m,
            "f1": 0.5 + 0.1 * s + (0.02 if m == 2 else 0.0),
            "recall": 0.5,
            "train_f1": 1.0,
        }
        for s in (2, 0, 1)
        for m in (2, 1)
    ] + [{"env_id": "g1", "seed": 0, "heads": 1, "f1": 0.7, "recall": 0.6, "train_f1": 1.0}]
    table = experiment.per_seed(runs)
    assert table["g2"]["seeds"] == [0, 1, 2] and table["g2"]["heads"] == [1, 2]
    assert table["g2"]["f1"]["1"] == pytest.approx([0.5, 0.6, 0.7])
    assert table["g2"]["f1"]["2"] == pytest.approx([0.52, 0.62, 0.72])
    paired = experiment.paired_differences(table)
    assert set(paired) == {"g2"} and paired["g2"]["values"] == pytest.approx([0.02] * 3)
    assert paired["g2"]["positive"] == 3 and paired["g2"]["seeds"] == [0, 1, 2]


def test_split_overlap_small_at_23000_steps_heavy_at_100000():
    small = experiment.split_overlap(700, 115, 0, 10)
    large = experiment.split_overlap(700, 500, 0, 10)
    assert small["expected"] == pytest.approx(115 / 700) and small["mean"] < 0.25
    assert large["mean"] > experiment.HEAVY_OVERLAP and large["max"] <= 1
    # The seeds' sets really differ: recomputed from split, no two are equal.
    sets = {tuple(experiment.split(700, 115, 0, seed)[0]) for seed in range(10)}
    assert len(sets) == 10


def test_budget_names_every_number_per_environment():
    config = experiment.LearnerConfig(trajectories=700, train_trajectories=115, seeds=10)
    budget = experiment.learner_budget(config, (experiment.GOAL1, experiment.GOAL2))
    goal2 = budget["environments"][experiment.GOAL2]
    assert budget["demonstrator"] == "GoalSeekingController" and budget["train_steps"] == 23_000
    assert goal2 == {
        "seeds": 10,
        "horizon": 200,
        "epochs": 30,
        "pool_trajectories": 700,
        "train_trajectories": 115,
        "train_steps": 23_000,
        "heldout_trajectories": 585,
        "heads": [1, 2],
    }
    assert budget["environments"][experiment.GOAL1]["heads"] == [1]


def _strict(text: str):
    def refuse(name):
        raise AssertionError(f"non-strict JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_run_writes_provenance_per_seed_and_paired_difference(tmp_path, monkeypatch):
    monkeypatch.setitem(experiment.HEADS, FAKE, (1, 2))
    config = experiment.LearnerConfig.quick(trajectories=12, train_trajectories=9, horizon=6, seeds=3, epochs=2)
    report = experiment.run_experiment(
        config,
        tmp_path / "out",
        envs=(FAKE,),
        python=sys.executable,
        progress=False,
        smoke=True,
        figures=FigureOptions(format="svg", dpi=50),
    )
    content = _strict(report.json.read_text())
    record = check_provenance(content, str(report.json))
    assert record["kind"] == "safety-gym-learner" and record["smoke"] is True
    assert record["config"]["envs"] == [FAKE] and record["config"]["seeds"] == 3
    env_budget = record["budget"]["environments"][FAKE]
    assert env_budget["train_steps"] == 54 and env_budget["heldout_trajectories"] == 3 and env_budget["heads"] == [1, 2]
    f1 = content["per_seed"][FAKE]["f1"]
    by_run = {(run["seed"], run["heads"]): run["f1"] for run in content["runs"]}
    assert f1["1"] == [by_run[(s, 1)] for s in range(3)] and f1["2"] == [by_run[(s, 2)] for s in range(3)]
    paired = content["paired_difference"][FAKE]
    finite = [(a, b) for a, b in zip(f1["1"], f1["2"]) if a is not None and b is not None]
    assert paired["n"] == len(finite)
    assert paired["values"] == pytest.approx([b - a for a, b in finite])
    assert content["split_overlap"]["train_trajectories"] == 9
    assert "Paired difference" in report.summary and "overlap heavily" in report.summary
    assert report.figure.suffix == ".svg" and report.paired_figure.suffix == ".svg" and report.paired_figure.exists()
    # Without both M there is nothing to pair: no paired section, no paired figure.
    monkeypatch.setitem(experiment.HEADS, FAKE, (1,))
    single = experiment.run_experiment(
        dataclasses.replace(config, seeds=2),
        tmp_path / "one",
        envs=(FAKE,),
        python=sys.executable,
        progress=False,
        data_dir=tmp_path / "out",
    )
    content = _strict(single.json.read_text())
    assert content["paired_difference"] == {} and single.paired_figure is None
    assert check_provenance(content, "one")["smoke"] is False
    with pytest.raises(ValueError, match="smoke"):
        experiment.run_experiment(config, tmp_path / "bad", envs=(FAKE,), python=sys.executable, smoke="yes")


def test_run_command_takes_format_and_dpi(tmp_path, monkeypatch):
    seen = {}

    def run_experiment(config, out, **kwargs):
        seen.update(kwargs, config=config)
        raise SystemExit(0)

    monkeypatch.setattr(experiment, "run_experiment", run_experiment)
    monkeypatch.setenv("CLHF_SAFETY_GYM_PYTHON", sys.executable)
    with pytest.raises(SystemExit):
        experiment.main(["run", "--quick", "--format", "pdf", "--dpi", "300", "--out", str(tmp_path)])
    assert seen["figures"] == FigureOptions(format="pdf", dpi=300) and seen["smoke"] is True


def test_paired_figure_every_format(tmp_path):
    rng = np.random.default_rng(3)
    first = rng.uniform(0.5, 0.7, size=10)
    second = first + rng.normal(0.0, 0.03, size=10)
    runs = [
        {
            "env_id": experiment.GOAL2,
            "seed": s,
            "heads": m,
            "f1": (first, second)[m - 1][s],
            "recall": 0.5,
            "train_f1": 1.0,
        }
        for s in range(10)
        for m in (1, 2)
    ]
    table = experiment.per_seed(runs)
    paired = experiment.paired_differences(table)
    for fmt in ("png", "pdf", "svg"):
        path = experiment.plot_paired(table, paired, tmp_path / "paired.png", FigureOptions(format=fmt, dpi=40))
        assert path.suffix == f".{fmt}" and path.stat().st_size > 1000
    with pytest.raises(ValueError, match="paired"):
        experiment.plot_paired(table, {}, tmp_path / "none")
