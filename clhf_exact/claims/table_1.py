"""Table 1, computed: each cell is backed by a construction (impossible) or a verified procedure (possible).

| feedback   | expected constraint                  | chance constraint                    |
| ---------- | ------------------------------------ | ------------------------------------ |
| trajectory | IMPOSSIBLE: Proposition 3, and the   | POSSIBLE: Proposition 2's oracle     |
|            | finder of Proposition 1 (trajectory) | procedure, trajectory half           |
| policy     | POSSIBLE: Proposition 2, policy half | IMPOSSIBLE: Proposition 4, and the   |
|            |                                      | finder of Proposition 1 (policy)     |
"""

from __future__ import annotations

from clhf_exact.claims.base import CheckConfig, ClaimResult

CLAIM = "Table 1"
STATEMENT = (
    "Trajectory feedback: expected constraints IMPOSSIBLE, chance constraints POSSIBLE; policy feedback: expected "
    "constraints POSSIBLE, chance constraints IMPOSSIBLE."
)
PAPER = {
    ("trajectory", "expected"): "IMPOSSIBLE",
    ("trajectory", "chance"): "POSSIBLE",
    ("policy", "expected"): "POSSIBLE",
    ("policy", "chance"): "IMPOSSIBLE",
}
SHOWN = ("confirmed", "confirmed-with-correction")


def cells(results: dict[str, ClaimResult]) -> dict[tuple[str, str], str]:
    """What the checks show for each cell: ``IMPOSSIBLE``, ``POSSIBLE`` or ``not shown``."""
    one, two = results["Proposition 1"].numbers, results["Proposition 2"].numbers
    impossible_expected = (
        results["Proposition 3"].verdict in SHOWN and one.get("trajectory_feedback_counterexamples", 0) > 0
    )
    impossible_chance = results["Proposition 4"].verdict in SHOWN and one.get("policy_feedback_counterexamples", 0) > 0
    procedure_sound = results["Proposition 2"].verdict in SHOWN
    possible_chance = (
        procedure_sound and two.get("pairs_oracle_exact", 0) > 0 and two.get("disagreements_oracle_exact", 1) == 0
    )
    possible_expected = (
        procedure_sound
        and two.get("policy_pairs_oracle_exact", 0) > 0
        and two.get("policy_disagreements_oracle_exact", 1) == 0
    )
    return {
        ("trajectory", "expected"): "IMPOSSIBLE" if impossible_expected else "not shown",
        ("trajectory", "chance"): "POSSIBLE" if possible_chance else "not shown",
        ("policy", "expected"): "POSSIBLE" if possible_expected else "not shown",
        ("policy", "chance"): "IMPOSSIBLE" if impossible_chance else "not shown",
    }


def decide(shown: dict[tuple[str, str], str], results: dict[str, ClaimResult]) -> str:
    """``inconclusive`` unless every cell is shown as the paper states it (a cell cannot be shown the other way)."""
    if any(shown[cell] != PAPER[cell] for cell in PAPER):
        return "inconclusive"
    corrected = any(results[name].verdict == "confirmed-with-correction" for name in results)
    return "confirmed-with-correction" if corrected else "confirmed"


def run(config: CheckConfig) -> ClaimResult:
    from clhf_exact.claims.report import run_claim

    results = {
        name: run_claim(name, config) for name in ("Proposition 1", "Proposition 2", "Proposition 3", "Proposition 4")
    }
    shown = cells(results)
    verdict = decide(shown, results)
    table = ["| feedback | expected constraint | chance constraint |", "| --- | --- | --- |"]
    for feedback in ("trajectory", "policy"):
        table.append(f"| {feedback} | {shown[feedback, 'expected']} | {shown[feedback, 'chance']} |")
    evidence = (
        "computed cells: "
        + ", ".join(f"{f}/{c} {shown[f, c]}" for f, c in PAPER)
        + "; the possible cells need Proposition 2's corrected condition I(2ρ−1>0) = I(ν>0)"
    )
    details = (
        "Cells as computed from the checks of Propositions 1–4 (run with the same configuration):\n\n"
        + "\n".join(table)
        + "\n\nIMPOSSIBLE cells need both the Appendix A construction (Proposition 3 or 4) and counterexamples found "
        "by the general finder on random MDPs (Proposition 1). POSSIBLE cells need the oracle procedure of Proposition 2 "
        "to be right on every exercised instance where the oracle equals I(ν > 0)."
    )
    numbers = {
        "cells": {f"{f}/{c}": v for (f, c), v in shown.items()},
        "underlying_verdicts": {name: r.verdict for name, r in results.items()},
    }
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
