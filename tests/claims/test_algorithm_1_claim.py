"""The two Algorithm 1 rows.

"Algorithm 1 as printed": the identities (line 15 = ∇L, line 17 = −∂L/∂η), strong duality and the natural-gradient
twin decide; a broken dual step or a step that is not ∇L refutes it, the plain gradient's slow convergence only
makes it inconclusive. "CCPG as run in Section 6 (PPO)": decided from a saved sampled FrozenLake summary with
provenance; perturbing that summary (fewer compliant seeds, a larger gap, a smoke flag, fewer seeds) changes the
verdict. The errata are verified by runs with and without each fix.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from clhf_exact.claims import algorithm_1
from clhf_exact.claims.base import CheckConfig
from clhf_exact.claims.evidence import SHIPPED_DIR
from clhf_exact.experiments.provenance import provenance
from clhf_exact.learning.ccpg import ccpg_exact, dual_step, softplus

#: The cheapest instance (5×5 lake, one hole, H = 20) and a sweep small enough for a test.
SHORT = 2
TINY_SWEEP = {
    "instances": (SHORT,),
    "alphas": (1e3,),
    "checkpoints": (5, 10),
    "twin_instances": (SHORT,),
    "twin_iterations": 200,
}


def _flipped(eta, violation, delta, dual_learning_rate):
    """Line 17 with the wrong sign: η grows while P < δ, so λ falls exactly when the constraint is violated."""
    return dual_step(eta, delta, violation, dual_learning_rate)


def _uncentred(reached, probs, lagrangian):
    """Line 15's expectation without the softmax centring (μπL, not μπ(L − πᵀL)): not the gradient of L."""
    return reached[:, None] * probs * lagrangian


def test_the_natural_twin_is_the_library_exact_twin():
    instance = algorithm_1.instances()[SHORT]
    mine = algorithm_1.primal_dual(
        instance.mdp,
        instance.costs,
        instance.delta,
        iterations=20,
        gradient="natural",
        learning_rate=algorithm_1.LEARNING_RATE,
        dual_learning_rate=algorithm_1.DUAL_LEARNING_RATE,
    )
    library = ccpg_exact(instance.mdp, instance.costs, instance.delta, iterations=20)
    assert mine["value"] == pytest.approx(library.value, abs=1e-12)
    assert mine["violation_probability"] == pytest.approx(library.violation_probability, abs=1e-12)
    assert mine["selected_iteration"] == library.selected_iteration


def test_the_as_printed_step_is_the_exact_gradient_of_the_lagrangian():
    """One plain step from the uniform policy moves v − λP by α‖∇‖² to first order: half the step size, half the
    first-order change."""
    instance = algorithm_1.instances()[SHORT]
    runs = [
        algorithm_1.primal_dual(instance.mdp, instance.costs, instance.delta, iterations=iterations, learning_rate=rate)
        for iterations, rate in ((0, 1.0), (1, 1e-3), (1, 5e-4))
    ]
    lam = softplus(0.0)
    gains = [
        (run["final_value"] - lam * run["final_violation"])
        - (runs[0]["final_value"] - lam * runs[0]["final_violation"])
        for run in runs[1:]
    ]
    assert gains[0] > 0
    assert abs(gains[0] / gains[1] - 2.0) < 1e-2


def test_gradient_identity_holds_for_lines_15_and_17_and_fails_for_wrong_ones():
    instance = algorithm_1.instances()[SHORT]
    right = algorithm_1.gradient_identity(instance, np.random.default_rng(3))
    assert right["policy_relative_error"] < 1e-6 and right["dual_relative_error"] < 1e-6
    assert right["gradient_norm"] > 1e-4
    wrong_step = algorithm_1.gradient_identity(instance, np.random.default_rng(3), step=_uncentred)
    assert wrong_step["policy_relative_error"] > 100 * algorithm_1.IDENTITY_TOLERANCE
    wrong_dual = algorithm_1.gradient_identity(instance, np.random.default_rng(3), dual=_flipped)
    assert wrong_dual["dual_relative_error"] == pytest.approx(2.0)


@pytest.fixture(scope="module")
def correct():
    return algorithm_1.run(CheckConfig(), sweep=TINY_SWEEP)


def test_the_correct_iteration_is_inconclusive_with_the_finding_named(correct):
    assert correct.verdict == "inconclusive"
    assert correct.numbers["instances"][0]["twin"]["outcome"] == "met"
    assert "finding: the plain softmax gradient does not reach the criterion within 10 iterations" in correct.evidence
    assert "refuted" not in correct.evidence
    assert all(c.verified for c in correct.corrections)
    json.dumps(correct.numbers)


def test_a_broken_dual_step_flips_the_as_printed_row_to_refuted(correct):
    instance = algorithm_1.instances()[SHORT]
    broken = algorithm_1.check_instance(instance, (1e3,), (10,), 200, dual=_flipped)
    assert broken["twin"]["outcome"] == "failed"  # λ → 0: the twin settles at the unconstrained optimum
    assert broken["twin"]["final_violation"] > instance.delta + algorithm_1.VIOLATION_SLACK
    assert algorithm_1.run(CheckConfig(), dual=_flipped, sweep=TINY_SWEEP).verdict == "refuted"
    assert correct.verdict != "refuted"


def test_a_step_without_the_softmax_centring_is_refuted(correct):
    result = algorithm_1.run(CheckConfig(), step=_uncentred, sweep=dict(TINY_SWEEP, twin_instances=()))
    assert result.verdict == "refuted"
    assert result.numbers["identity"]["policy_relative_error"] > algorithm_1.IDENTITY_TOLERANCE
    assert correct.numbers["identity"]["policy_relative_error"] <= algorithm_1.IDENTITY_TOLERANCE


def test_the_rule_confirms_only_when_the_plain_gradient_meets_everywhere(correct):
    numbers = copy.deepcopy(correct.numbers)
    assert algorithm_1.decide(numbers) == "inconclusive"
    row = numbers["instances"][0]
    met = dict(row["plain"][0]["checkpoints"][-1], outcome="met")
    others = [dict(row, instance=instance.name) for instance in algorithm_1.instances()]
    for other in others:
        other["plain"] = [dict(other["plain"][0], checkpoints=[met])]
    assert algorithm_1.decide(dict(numbers, instances=others)) == "confirmed"
    assert algorithm_1.decide(dict(numbers, instances=others[:2])) == "inconclusive"  # not every instance
    assert algorithm_1.decide(dict(numbers, max_abs_duality_gap=1e-3, instances=others)) == "refuted"


def test_the_plain_gradient_plateau_where_the_start_violates_almost_surely():
    """The moving-constraint lake: the uniform start violates with probability ≈ 1, so P_h ≈ 1 for every action
    and the plain step of P is tiny next to the natural gradient's."""
    instance = algorithm_1.instances()[1]
    start = algorithm_1.primal_dual(instance.mdp, instance.costs, instance.delta, iterations=0)
    assert start["start_violation"] > 0.999
    assert start["start_violation_step"] < 1e-4
    assert start["start_natural_violation_step"] > 1e3 * start["start_violation_step"]


def test_the_errata_runs_differ_from_the_reading():
    errata = algorithm_1.check_errata(algorithm_1.instances()[SHORT])
    assert errata["reading"]["outcome"] == "met"
    assert algorithm_1._differs(errata["no_reset"], errata["reading"])
    assert algorithm_1._differs(errata["eta_summed"], errata["reading"])
    assert not algorithm_1._differs(errata["reading"], errata["reading"])
    assert errata["delta_zero"]["eta_never_decreases"]


# ---------------------------------------------------------------------------------------------------------------
# CCPG as run in Section 6 (PPO)

#: Measured: `clhf-exact frozenlake --variant binding --methods ccpg-tc,ccpg-pc --optimizer sampled`, 5 seeds (README).
MEASURED_TC = {
    "variant": "binding",
    "method": "ccpg-tc",
    "steps": 0,
    "trajectories": 0,
    "seeds": 5,
    "optimum": 29.0518,
    "unconstrained_optimum": 29.4386,
    "compliant": 5,
    "optimised_compliant": 5,
    "return_mean": 26.05,
    "return_se": 0.10,
    "violation_mean": 0.094,
    "violation_se": 0.002,
    "gap_mean": 0.104,
    "gap_se": 0.003,
}


def _sampled_summary() -> dict:
    """A shipped sampled FrozenLake summary meeting the row's minimum if there is one, else one in the format of
    `clhf-exact frozenlake` (run_experiment) with the measured TC row and its provenance."""
    minimum = algorithm_1.SECTION_6_MINIMUM
    for path in sorted(SHIPPED_DIR.glob("*.json")):
        content = json.loads(path.read_text())
        record = content.get("provenance", {})
        if (
            record.get("kind") == "frozenlake"
            and not record.get("smoke")
            and algorithm_1.section_6_rows(content)
            and not minimum.shortfalls(minimum.budget(content))
        ):
            return content
    budget = {
        "horizon": 50,
        "iterations": 200,
        "optimizer": "sampled",
        "min_seeds": 5,
        "max_steps": 0,
        "steps": [0],
        "methods": ["ccpg-tc"],
        "variants": ["binding"],
        "points": 5,
    }
    return {
        "provenance": provenance("frozenlake", {"optimizer": "sampled", "iterations": 200}, budget, smoke=False),
        "optimizer": "sampled",
        "rows": [MEASURED_TC],
    }


def _with_tc(summary: dict, **changes) -> dict:
    changed = copy.deepcopy(summary)
    changed["rows"] = [
        dict(row, **changes) if row.get("method") == "ccpg-tc" and row.get("variant") == "binding" else row
        for row in changed["rows"]
    ]
    return changed


def _row(tmp_path, summary: dict) -> str:
    folder = tmp_path / "run"
    folder.mkdir(exist_ok=True)
    (folder / "summary_sampled.json").write_text(json.dumps(summary))
    return algorithm_1.run_section_6(CheckConfig(results=(folder,), shipped_evidence=False))


def test_a_perturbed_sampled_summary_flips_the_section_6_row(tmp_path):
    summary = _sampled_summary()
    verdict = algorithm_1.decide_section_6(summary)
    assert verdict in ("confirmed", "inconclusive", "refuted")
    decided = _row(tmp_path, summary)
    assert decided.verdict == verdict and "summary_sampled.json" in decided.evidence
    met = _with_tc(summary, compliant=5, seeds=5, violation_mean=0.094, gap_mean=0.104)
    assert algorithm_1.decide_section_6(met) == "confirmed"
    assert _row(tmp_path, _with_tc(met, compliant=1, violation_mean=0.15)).verdict == "refuted"
    assert _row(tmp_path, _with_tc(met, gap_mean=algorithm_1.SECTION_6_GAP + 0.01)).verdict == "inconclusive"
    assert _row(tmp_path, _with_tc(met, compliant=3)).verdict == "inconclusive"  # 3/5 < 80%


def test_the_section_6_row_is_decided_only_by_runs_meeting_the_minimum(tmp_path):
    summary = _with_tc(_sampled_summary(), compliant=5, seeds=5, violation_mean=0.094, gap_mean=0.104)
    smoke = copy.deepcopy(summary)
    smoke["provenance"] = provenance("frozenlake", {"quick": True}, summary["provenance"]["budget"], smoke=True)
    assert _row(tmp_path, smoke).verdict == "not-checked"
    short = copy.deepcopy(summary)
    short["provenance"] = provenance(
        "frozenlake", {"seeds": 2}, dict(summary["provenance"]["budget"], min_seeds=2), smoke=False
    )
    result = _row(tmp_path, short)
    assert result.verdict == "inconclusive" and "min_seeds 2 < 5" in result.evidence
    exact = copy.deepcopy(summary)
    exact["provenance"] = provenance(
        "frozenlake", {"optimizer": "exact"}, dict(summary["provenance"]["budget"], optimizer="exact"), smoke=False
    )
    assert _row(tmp_path, exact).verdict != "confirmed"
    empty = algorithm_1.run_section_6(CheckConfig(results=(tmp_path / "nothing",), shipped_evidence=False))
    assert empty.verdict == "not-checked" and "clhf-exact frozenlake" in empty.evidence
