"""The Algorithm 1 row is decided by runs on real instances: a short run cannot confirm it, a broken dual step
(line 17 with its sign flipped) turns Algorithm 1 as written into an outright failure and the verdict into
``refuted``."""

from __future__ import annotations

from clhf_exact.ccpg import dual_step
from clhf_exact.claims import algorithm_1


def test_a_short_twin_run_misses_the_criterion_and_the_default_run_meets_it():
    short = algorithm_1.check_algorithm_1(iterations=3)
    assert short["relative_gap"] > algorithm_1.GAP_TOLERANCE
    assert algorithm_1.outcome(short["relative_gap"], short["violation_probability"], short["delta"],
                               short["feasible"]) != "met"
    numbers = algorithm_1.check_algorithm_1(iterations=200)
    assert algorithm_1.outcome(numbers["relative_gap"], numbers["violation_probability"], numbers["delta"],
                               numbers["feasible"]) == "met"
    assert algorithm_1.outcome(numbers["relative_gap"], numbers["delta"] + 0.01, numbers["delta"], True) == "failed"


def _flipped(eta, violation, delta, dual_learning_rate):
    """Line 17 with the wrong sign: η grows while P < δ, so λ falls exactly when the constraint is violated."""
    return dual_step(eta, delta, violation, dual_learning_rate)


def test_a_broken_dual_step_flips_the_verdict_to_refuted():
    instance = algorithm_1.instances()[2]
    correct = algorithm_1.check_instance(instance, iterations=200, twin=True)
    assert correct["binding"]
    assert correct["as_written"]["outcome"] != "failed"
    assert correct["twin"]["outcome"] == "met"
    assert algorithm_1.decide({"instances": [correct]}) == "inconclusive"
    assert algorithm_1.check_instance(instance, iterations=200)["twin"] is None  # nothing to attribute
    broken = algorithm_1.check_instance(instance, iterations=200, dual=_flipped)
    assert broken["as_written"]["outcome"] == "failed"
    assert broken["as_written"]["final_violation"] > instance.delta + algorithm_1.VIOLATION_SLACK
    assert algorithm_1.decide({"instances": [broken]}) == "refuted"


def test_the_as_written_step_is_the_exact_gradient_of_the_lagrangian():
    """One step of :func:`algorithm_1_as_written` from the uniform policy moves v − λP by α‖∇‖² to first order:
    a smaller step size gives a proportionally smaller first-order change, so the step is a gradient step."""
    instance = algorithm_1.instances()[2]
    zero = algorithm_1.algorithm_1_as_written(instance.mdp, instance.costs, instance.delta, iterations=0)
    small = algorithm_1.algorithm_1_as_written(instance.mdp, instance.costs, instance.delta, iterations=1,
                                               learning_rate=1e-3)
    smaller = algorithm_1.algorithm_1_as_written(instance.mdp, instance.costs, instance.delta, iterations=1,
                                                 learning_rate=5e-4)
    lam = algorithm_1.softplus(0.0)
    gain = (small["final_value"] - lam * small["final_violation"]) - (zero["final_value"] - lam * zero["final_violation"])
    half = (smaller["final_value"] - lam * smaller["final_violation"]) - (zero["final_value"] - lam * zero["final_violation"])
    assert gain > 0
    assert abs(gain / half - 2.0) < 1e-2
