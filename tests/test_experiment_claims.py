"""The Section 6 experiment rows read the experiments' saved results (their real file layout, written here into a
temporary working directory) and are ``not-checked``, saying which command to run, when nothing was saved."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from clhf_exact.claims import CLAIMS, CheckConfig, experiments
from clhf_exact.claims.report import PERTURBATION_TESTS


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _write(path: Path, content: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(content))


def _pc(compliant: int, violation: float, f1: float = 0.95, ret: float = 29.0) -> dict:
    return {"variant": "binding", "method": "ccpg-pc", "steps": 50000, "seeds": 5, "compliant": compliant,
            "violation_mean": violation, "exact_f1_mean": f1, "return_mean": ret}


def test_nothing_saved_is_not_checked_with_the_command_to_run(in_tmp):
    for run, command in ((experiments.run_figures_3_4, "clhf-exact frozenlake"),
                         (experiments.run_figure_5, "clhf-exact safety-gym ccpg"),
                         (experiments.run_figure_6, "clhf-exact safety-gym run")):
        result = run(CheckConfig())
        assert result.verdict == "not-checked" and command in result.evidence


def test_figures_3_4_row_reads_the_saved_summary(in_tmp):
    path = in_tmp / experiments.FROZEN_LAKE_DIR / "summary_sampled.json"
    icrl = {"variant": "binding", "method": "icrl", "steps": 50000, "seeds": 5, "compliant": 5,
            "violation_mean": 0.05, "return_mean": 20.0}
    _write(path, {"rows": [_pc(0, 0.15)], "config": {}})
    assert experiments.run_figures_3_4(CheckConfig()).verdict == "refuted"
    _write(path, {"rows": [_pc(3, 0.091)], "config": {}})
    assert experiments.run_figures_3_4(CheckConfig()).verdict == "inconclusive"
    _write(path, {"rows": [_pc(5, 0.09), icrl], "config": {}})
    assert experiments.run_figures_3_4(CheckConfig()).verdict == "confirmed"
    _write(path, {"rows": [_pc(5, 0.09), dict(icrl, return_mean=30.0)], "config": {}})
    assert experiments.run_figures_3_4(CheckConfig()).verdict == "inconclusive"


def test_figure_5_row_reads_the_saved_run(in_tmp):
    learner = {"summary": [{"env_id": experiments.GOAL1, "heads": 1, "seeds": 5, "f1_mean": 0.95, "f1_se": 0.01}]}
    _write(in_tmp / experiments.SAFETY_GYM_DIR / "results.json", learner)
    run = {"cost": "learned", "seeds": 2, "iterations": 50, "violation_last_mean": 0.3, "return_mean_last_mean": 1.0}
    path = in_tmp / experiments.SAFETY_GYM_CCPG_DIR / "results.json"
    _write(path, {"summary": [run], "config": {}})
    assert experiments.run_figure_5(CheckConfig()).verdict == "inconclusive"
    _write(path, {"summary": [dict(run, violation_last_mean=0.1)], "config": {}})
    assert experiments.run_figure_5(CheckConfig()).verdict == "confirmed"


def test_figure_6_row_reads_the_saved_learner(in_tmp):
    path = in_tmp / experiments.SAFETY_GYM_DIR / "results.json"

    def rows(one: float, two: float) -> dict:
        return {"summary": [{"env_id": experiments.GOAL2, "heads": m, "seeds": 5, "f1_mean": f1, "f1_se": 0.02}
                            for m, f1 in ((1, one), (2, two))], "config": {}}

    for one, two, verdict in ((0.609, 0.582, "inconclusive"), (0.6, 0.8, "confirmed"), (0.8, 0.6, "refuted")):
        _write(path, rows(one, two))
        assert experiments.run_figure_6(CheckConfig()).verdict == verdict


def test_every_row_has_a_perturbation_test_that_exists():
    assert {claim for claim, _, _ in CLAIMS} == {claim for claim, _, _ in PERTURBATION_TESTS}
    root = Path(__file__).resolve().parent.parent
    for _, test, _ in PERTURBATION_TESTS:
        file, _, name = test.partition("::")
        text = (root / file).read_text()
        assert re.search(rf"^def {re.escape(name)}\(", text, re.MULTILINE), test
