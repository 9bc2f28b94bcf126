"""The claim checks decide their verdicts, and `clhf-exact check` writes the report."""

from __future__ import annotations

import json

import numpy as np
import pytest

import clhf_exact as ce
from clhf_exact import cli
from clhf_exact.claims import CLAIMS, CheckConfig, run_claim, theorem_2
from clhf_exact.claims import report as report_module


def test_theorem_2_is_confirmed():
    result = run_claim("Theorem 2", CheckConfig(seed=3))
    assert result.verdict == "confirmed"
    assert result.numbers["max_abs_error_vs_autograd"] < 1e-12
    assert result.numbers["instances_with_exact_ties"] > 0


def test_a_wrong_gradient_formula_is_refuted():
    """Dropping the −π(b | s) part of the softmax score (∇_b ln π(a) = I(a = b) − π(b)) must flip the verdict."""

    def without_normalisation(mdp, logits, costs):
        layered = ce.layered_mdp(mdp, costs)
        policy = ce.MarkovPolicy(ce.softmax(logits))
        occupancy = ce.node_distribution(layered, policy)
        action_values, _ = ce.violation_values(layered, policy)
        gradient = np.zeros_like(logits)
        for h in range(mdp.horizon):
            weights = occupancy[h][:, None] * policy.layer_probs(layered, h) * action_values[h]
            np.add.at(gradient[h], layered.layers[h].states, weights)
        return gradient

    assert theorem_2.run(CheckConfig(seed=1), estimator=without_normalisation).verdict == "refuted"
    numbers = theorem_2.check_identity(n_instances=5, n_finite_difference=2)
    assert theorem_2.decide(dict(numbers, max_abs_error_vs_finite_differences=1e-3)) == "refuted"
    assert theorem_2.decide(dict(numbers, largest_gradient_entry=0.0)) == "inconclusive"


def test_check_command_writes_report_and_json(tmp_path, capsys):
    assert cli.main(["check", "--out", str(tmp_path), "--no-progress"]) == 0
    payload = json.loads((tmp_path / "results.json").read_text())
    names = [entry["claim"] for entry in payload["claims"]]
    assert names == [claim for claim, _, _ in CLAIMS]
    for required in (
        "Proposition 1",
        "Proposition 2",
        "Proposition 3",
        "Proposition 4",
        "Table 1",
        "Theorem 1",
        "Theorem 2",
        "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)",
        "CCPG as run in Section 6 (PPO)",
    ):
        assert required in names
    for entry in payload["claims"]:
        assert entry["verdict"] in {"confirmed", "confirmed-with-correction", "refuted", "inconclusive", "not-checked"}
        assert entry["evidence"]
    report = (tmp_path / "report.md").read_text()
    assert "| Theorem 2 | confirmed |" in report
    assert "Theorem 2" in capsys.readouterr().out


def test_check_command_exits_non_zero_when_a_check_errors(tmp_path, monkeypatch):
    def broken(name, config):
        if name == "Theorem 2":
            raise RuntimeError("deliberately broken")
        return original(name, config)

    original = report_module.run_claim
    # Two rows suffice: the broken check and one that still runs after it.
    monkeypatch.setattr(report_module, "CLAIMS", tuple(c for c in CLAIMS if c[0] in ("Theorem 2", "Proposition 3")))
    monkeypatch.setattr(report_module, "run_claim", broken)
    assert cli.main(["check", "--out", str(tmp_path), "--no-progress"]) == 1
    payload = json.loads((tmp_path / "results.json").read_text())
    verdicts = {e["claim"]: e["verdict"] for e in payload["claims"]}
    assert verdicts["Theorem 2"] == "inconclusive"
    assert verdicts["Proposition 3"] == "confirmed-with-correction"


def test_unknown_claim_is_a_clear_error():
    with pytest.raises(ValueError, match=r"claim: expected one of \[.*'Theorem 2'.*\], got 'Theorem 9'"):
        run_claim("Theorem 9", CheckConfig())
