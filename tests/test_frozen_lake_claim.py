"""Section 6.1: the binding search and its verdict are computed."""

from __future__ import annotations

from fractions import Fraction

import pytest

from clhf_exact.claims import frozen_lake as claim
from clhf_exact.envs import frozen_lake_variant


def test_paper_constraint_does_not_bind_and_binding_variant_does():
    paper = claim.binding_gap()
    assert paper["unconstrained_policy_violation"] == 0.0  # > 30 danger steps are needed to violate (0.2·d − 0.3·(50 − d) > 0)
    assert not paper["binds"]
    assert paper["unconstrained_value"] == pytest.approx(29.438563371, abs=1e-8)
    binding = claim.binding_gap(**{"safe_cost": Fraction(-1, 50)})
    assert binding["binds"] and binding["constrained_violation"] <= 0.1 + 1e-9
    assert frozen_lake_variant("binding").costs.values.max() == 0.2


def test_search_and_verdict_follow_the_numbers():
    assert claim.first_binding([Fraction(-3, 10), Fraction(-1, 10)], "safe_cost") is None
    assert claim.first_binding([Fraction(-3, 100), Fraction(-2, 100), Fraction(-1, 100)], "safe_cost") == Fraction(-1, 50)
    numbers = {"paper": {"binds": False, "unconstrained_value": 29.4}}
    assert claim.decide(numbers) == "refuted"
    assert claim.decide({"paper": {"binds": True, "unconstrained_value": 31.0}}) == "confirmed"


def test_unknown_variant():
    with pytest.raises(ValueError, match=r"name: expected one of \['binding', 'paper'\], got 'steep'"):
        frozen_lake_variant("steep")
