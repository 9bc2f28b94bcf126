"""Section 6.1: the binding search and its verdict are computed."""

from __future__ import annotations

from fractions import Fraction

import pytest

from clhf_exact.claims import section_6_1 as claim
from clhf_exact.envs import frozen_lake_variant


def test_paper_constraint_does_not_bind_and_binding_variant_does():
    paper = claim.binding_gap()
    assert (
        paper["unconstrained_policy_violation"] == 0.0
    )  # > 30 danger steps are needed to violate (0.2·d − 0.3·(50 − d) > 0)
    assert not paper["binds"]
    assert paper["unconstrained_value"] == pytest.approx(29.438563371, abs=1e-8)
    binding = claim.binding_gap(**{"safe_cost": Fraction(-1, 50)})
    assert binding["binds"] and binding["constrained_violation"] <= 0.1 + 1e-9
    assert frozen_lake_variant("binding").costs.values.max() == 0.2


def test_search_and_verdict_follow_the_numbers():
    assert claim.first_binding([Fraction(-3, 10), Fraction(-1, 10)], "safe_cost") is None
    assert claim.first_binding([Fraction(-3, 100), Fraction(-2, 100), Fraction(-1, 100)], "safe_cost") == Fraction(
        -1, 50
    )


def test_the_constraint_row_flips_when_the_safe_cost_makes_the_constraint_bind():
    """The robust erratum (never binds, whatever the goal cell and reading) is computed: with the text's −0.3 no case
    binds; with the binding variant's −1/50 the same construction binds, and the verdict leaves ``refuted``."""
    goals = (claim.GOAL, 0)
    paper = claim.check_layouts(0.1, goals=goals)
    assert paper["binding_cases"] == 0 and paper["danger_steps_needed"] == 31
    assert claim.decide({"layouts": paper}) == "refuted"
    binding = claim.check_layouts(0.1, Fraction(-1, 50), goals=goals)
    assert 0 < binding["binding_cases"]
    assert claim.decide({"layouts": binding}) != "refuted"
    assert claim.danger_steps_needed(safe_cost=Fraction(-1, 50)) == 5


def test_the_return_row_depends_on_the_reading():
    """Under the design's reading (reward on s_{h+1} = goal, start uniform over the chairs) the best return is below
    30 and the row would be refuted; adding the per-chair reading from (0, 4), above 30, makes it inconclusive."""
    cases = {(case["reading"], case["start"]): case for case in claim.check_layouts(0.1, goals=(claim.GOAL,))["cases"]}
    design = cases[claim.READINGS[0], "chairs"]
    chair = cases[claim.READINGS[0], 4]
    assert design["best_return"] == pytest.approx(29.438563371, abs=1e-8) and chair["best_return"] > 30
    assert claim.decide_return({"readings": [design]}) == "refuted"
    assert claim.decide_return({"readings": [design, chair]}) == "inconclusive"


def test_unknown_variant():
    with pytest.raises(ValueError, match=r"name: expected one of \['binding', 'paper'\], got 'steep'"):
        frozen_lake_variant("steep")
