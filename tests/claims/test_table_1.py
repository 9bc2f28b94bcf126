"""Table 1 is computed from the propositions' checks, and a failed underlying check changes it."""

from __future__ import annotations

import dataclasses

from clhf_exact.claims import CheckConfig, run_claim, table_1


def _results():
    config = CheckConfig(seed=0)
    return {
        name: run_claim(name, config) for name in ("Proposition 1", "Proposition 2", "Proposition 3", "Proposition 4")
    }


def test_table_1_cells_match_the_paper():
    results = _results()
    shown = table_1.cells(results)
    assert shown == table_1.PAPER
    assert table_1.decide(shown, results) == "confirmed-with-correction"


def test_a_refuted_construction_unsupports_its_cell():
    results = _results()
    results["Proposition 4"] = dataclasses.replace(results["Proposition 4"], verdict="refuted")
    shown = table_1.cells(results)
    assert shown["policy", "chance"] == "not shown"
    assert table_1.decide(shown, results) == "inconclusive"
    results = _results()
    numbers = dict(results["Proposition 2"].numbers, disagreements_oracle_exact=3)
    results["Proposition 2"] = dataclasses.replace(results["Proposition 2"], numbers=numbers)
    assert table_1.cells(results)["trajectory", "chance"] == "not shown"
