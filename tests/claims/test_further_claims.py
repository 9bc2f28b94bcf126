"""The claim rows beyond the headline results (ICRL weights, Figure 4 stability, Section 3, Section 4's table,
Theorem 1 at M > 1, Remark 2, Assumption 2, Markov duality): each computes its claim, and perturbing its
construction changes the verdict."""

from __future__ import annotations

import numpy as np
import pytest

from clhf_exact.claims import (
    assumption_2,
    figure_4_stability,
    icrl_weights,
    markov_duality,
    remark_2,
    section_3_oracle,
    section_4_table,
    theorem_1_tightness,
)
from clhf_exact.claims.base import CheckConfig

CONFIG = CheckConfig()


def test_icrl_weights_are_unusable_by_h_200_and_a_learner_equal_to_the_demonstrator_refutes():
    result = icrl_weights.run(CONFIG)
    assert result.verdict == "confirmed"
    frozen = result.numbers["lakes"]["FrozenLake 5×5"]
    assert all(row["first_unusable_H"] <= 200 for row in frozen)
    assert all(row["max_abs_log_mean"] < 1e-9 for row in frozen)  # E_L[ω] = 1: the pass is a likelihood ratio
    assert icrl_weights.run(CONFIG, learners={"same": "demonstrator"}).verdict == "refuted"


def test_icrl_weight_moments_match_a_direct_sum_over_trajectories():
    from clhf_exact.engine.trajectories import enumerate_trajectories
    from clhf_exact.envs.frozen_lake import frozen_lake

    mdp = frozen_lake(horizon=2).mdp
    rng = np.random.default_rng(0)
    target, behaviour = (rng.dirichlet(np.ones(5), size=(2, 25)) for _ in range(2))
    moments = icrl_weights.weight_moments(mdp, target, behaviour)
    support = enumerate_trajectories(mdp)
    steps = np.arange(2)[None, :]
    p_b = mdp.initial[support.states[:, 0]] * np.prod(
        mdp.transition[support.states[:, :-1], support.actions, support.states[:, 1:]]
        * behaviour[steps, support.states[:, :-1], support.actions],
        axis=1,
    )
    omega = np.prod(
        target[steps, support.states[:, :-1], support.actions]
        / behaviour[steps, support.states[:, :-1], support.actions],
        axis=1,
    )
    assert np.isclose(np.exp(moments["log_second_moment"]), np.sum(p_b * omega**2), rtol=1e-10)
    assert np.isclose(moments["log_max"], np.log(omega[p_b > 0]).max(), rtol=1e-10)


def _curve(values, violation):
    return {"return": list(values), "violation": list(violation)}


def test_figure_4_stability_reads_the_documented_curves_and_flips_with_them():
    steady = [_curve(np.linspace(0, 1, 20), np.linspace(0.5, 0.1, 20)) for _ in range(2)]
    wobbly = [_curve([0, 1, 0, 1, 0, 1, 0, 1], [0.1, 0.4, 0.1, 0.4, 0.1, 0.4, 0.1, 0.4]) for _ in range(2)]
    assert figure_4_stability.run(CONFIG, curves={"ccpg-pc": steady, "icrl": wobbly}).verdict == "confirmed"
    assert figure_4_stability.run(CONFIG, curves={"ccpg-pc": wobbly, "icrl": steady}).verdict == "refuted"
    assert figure_4_stability.run(CONFIG, curves={"ccpg-pc": steady[:1], "icrl": wobbly}).verdict == "inconclusive"
    assert figure_4_stability.run(CONFIG, curves={"ccpg-pc": steady, "icrl": steady}).verdict == "inconclusive"
    assert figure_4_stability.reversal([0, 0, 1, 2, 3]) == 0.0
    assert figure_4_stability.reversal([0, 0, 0, 1, 0, 1]) == pytest.approx(2.0)


def test_figure_4_curves_from_pipeline_points_use_the_true_violation():
    point = {
        "method": "icrl",
        "seed": 0,
        **{f"curve_return_{i:04d}": float(i) for i in range(3)},
        **{f"curve_violation_{i:04d}": 9.0 for i in range(3)},
        **{f"curve_true_violation_{i:04d}": 0.5 for i in range(3)},
        **{f"curve_iteration_{i:04d}": float(i) for i in range(3)},
    }
    curves = figure_4_stability.curves_from_points([point])
    assert curves["icrl"] == [{"seed": 0, "return": [0.0, 1.0, 2.0], "violation": [0.5, 0.5, 0.5]}]
    assert curves["ccpg-pc"] == []


def test_figure_4_reads_the_curves_of_a_saved_summary_meeting_its_minimum(tmp_path):
    import json

    from clhf_exact.experiments.provenance import provenance

    steady = np.linspace(0, 1, 20).tolist()
    wobbly = [0.0, 1.0] * 10

    def summary(pc, icrl, horizon=50):
        curves = [
            {
                "variant": "binding",
                "method": method,
                "steps": 50_000,
                "seed": seed,
                "iteration": [],
                "return": values,
                "violation": values,
                "true_violation": values,
            }
            for method, values in (("ccpg-pc", pc), ("icrl", icrl))
            for seed in range(2)
        ]
        budget = {"horizon": horizon, "min_seeds": 2, "methods": ["ccpg-pc", "icrl"]}
        return {"provenance": provenance("frozenlake", {"h": horizon}, budget, smoke=False), "curves": curves}

    config = CheckConfig(results=(tmp_path,), shipped_evidence=False)
    (tmp_path / "summary_exact.json").write_text(json.dumps(summary(steady, wobbly)))
    result = figure_4_stability.run(config)
    assert result.verdict == "confirmed" and "summary_exact.json" in result.numbers["source"]
    (tmp_path / "summary_exact.json").write_text(json.dumps(summary(wobbly, steady)))
    assert figure_4_stability.run(config).verdict == "refuted"
    assert (
        figure_4_stability.shipped_curves(CheckConfig(results=(tmp_path / "none",), shipped_evidence=False))[0] is None
    )
    (tmp_path / "summary_exact.json").write_text(json.dumps(summary(wobbly, steady, horizon=10)))
    curves, why = figure_4_stability.shipped_curves(config)
    assert curves is None and "horizon 10 ≠ 50" in why


@pytest.mark.slow
def test_figure_4_row_computes_its_curves_when_nothing_is_shipped():
    result = figure_4_stability.run(CheckConfig(results=(), shipped_evidence=False))
    assert "computed here" in result.numbers["source"] and "H = 10" in result.numbers["source"]
    assert result.verdict == figure_4_stability.decide(result.numbers)
    assert result.numbers["ccpg-pc"]["seeds"] == result.numbers["icrl"]["seeds"] == 2


def test_section_3_oracle_finds_the_optimum_and_a_wrong_oracle_refutes():
    result = section_3_oracle.run(CONFIG)
    assert result.verdict == "confirmed"
    assert all(row["oracle_consistent_on_classes"] for row in result.numbers["instances"])
    assert all(row["terminal_classes"] < row["valid_trajectories"] for row in result.numbers["instances"])
    assert section_3_oracle.run(CONFIG, oracle_error="most-probable").verdict == "refuted"


def test_section_4_table_loses_at_small_k_and_matches_past_full_coverage():
    result = section_4_table.run(CONFIG)
    assert result.verdict == "confirmed"
    assert section_4_table.run(CONFIG, sizes=(4000,)).verdict == "refuted"


def test_theorem_1_tightness_catches_errors_above_its_ratio_only():
    result = theorem_1_tightness.run(CONFIG)
    assert result.verdict == "confirmed-with-correction"
    ratio = result.numbers["tightness_ratio"]
    assert 1 < ratio < 100
    assert theorem_1_tightness.run(CONFIG, bound_scale=0.9 / ratio).verdict == "refuted"
    caught = theorem_1_tightness.run(CONFIG, bound_scale=0.5).verdict == "refuted"
    assert caught == result.numbers["two_fold_error_caught"]


def test_remark_2_needs_the_full_vector_for_two_constraints_only():
    result = remark_2.run(CONFIG)
    assert result.verdict == "confirmed-with-correction"
    assert result.corrections and result.corrections[0].verified
    single = remark_2.run(CONFIG, n_constraints=1)
    assert single.verdict == "confirmed" and not single.corrections


def test_assumption_2_holds_for_the_two_losses_and_fails_for_hinge_or_a_larger_sigma():
    assert assumption_2.run(CONFIG).verdict == "confirmed"
    assert assumption_2.run(CONFIG, losses=("logistic", "hinge")).verdict == "refuted"
    assert assumption_2.run(CONFIG, sigma_scale=1.2).verdict == "refuted"


def test_assumption_2_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="points"):
        assumption_2.check_loss(assumption_2.get_loss("logistic"), 1.0, points=2)


def test_markov_duality_gap_is_certified_and_closes_for_c_dependent_policies():
    result = markov_duality.run(CONFIG, seeds=[5])
    assert result.verdict == "confirmed"
    case = next(row for row in result.numbers["cases"] if row["certified"])
    assert case["primal_upper_bound"] < case["dual"] <= case["augmented_optimum"] + 1e-9
    closed = markov_duality.run(CONFIG, policies="augmented", seeds=[5])
    assert closed.verdict == "inconclusive"
    assert all(not row["certified"] for row in closed.numbers["cases"])


def test_markov_dual_by_breakpoints_equals_the_concave_hull():
    values = np.array([0.0, 0.3, 1.2, 0.9])
    violations = np.array([0.0, 0.0, 1.0, 0.6])
    dual = markov_duality.markov_dual(values, violations, 0.5)
    assert dual["dual"] == pytest.approx(dual["hull"])
    assert dual["hull"] == pytest.approx(0.3 + (0.9 - 0.3) * 0.5 / 0.6)
