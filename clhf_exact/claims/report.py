"""Run every claim check and write the report (`clhf-exact check`)."""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from pathlib import Path

import numpy as np
from tqdm import tqdm

from clhf_exact._files import atomic_write_text
from clhf_exact.claims.base import CheckConfig, ClaimResult, RegisteredClaim, check_registry
from clhf_exact.experiments.reporting import json_safe

#: The paper's formal claims in the paper's order, each with the module that checks it (its ``run``, or
#: ``module:function``), or the reason it is not checked. A claim without a check is reported as ``not-checked``,
#: never hidden. Checked here, on import (:func:`~clhf_exact.claims.base.check_registry`): a misspelt target raises.
CLAIMS: tuple[RegisteredClaim, ...] = check_registry(
    (
        (
            "Proposition 1",
            "Trajectory (policy) feedback may induce an E-CMDP (C-CMDP) whose safe policy is unsafe.",
            "clhf_exact.claims.proposition_1",
        ),
        (
            "Proposition 2",
            "With the oracle τ ↦ I(2ρ(+1|τ) − 1 > 0) and Assumption 1, C-CMDP safety is decidable.",
            "clhf_exact.claims.proposition_2",
        ),
        (
            "Proposition 3",
            "Trajectory feedback → E-CMDP impossibility (Appendix A construction).",
            "clhf_exact.claims.proposition_3",
        ),
        (
            "Proposition 4",
            "Policy feedback → C-CMDP impossibility (Appendix A construction).",
            "clhf_exact.claims.proposition_4",
        ),
        (
            "Table 1",
            "Trajectory feedback serves chance constraints, policy feedback expected constraints, not the other way round.",
            "clhf_exact.claims.table_1",
        ),
        (
            "Section 6.1 (constraint)",
            "In the modified FrozenLake the chance constraint shapes the optimum and its labels support Figure 3's recovery.",
            "clhf_exact.claims.section_6_1",
        ),
        (
            "Section 6.1 (return)",
            "In the modified FrozenLake the method achieves a return of more than 30.",
            "clhf_exact.claims.section_6_1:run_return",
        ),
        (
            "Section 4",
            "The learned d_w = max_m Σ_h ĉ_{w,m} estimates the oracle; the C-CMDP solved with learned costs is safe under the true costs; M = 2 beats M = 1 on two constraints.",
            "clhf_exact.claims.section_4",
        ),
        (
            "Theorem 1",
            "ERM of the decision function: high-probability bound on L_{2,K}(d̂, d*).",
            "clhf_exact.claims.theorem_1",
        ),
        (
            "Theorem 2",
            "∇P(ν(T) > 0) = Σ_h E[P_h(S_h, A_h, C_h) ∇ ln π_h(A_h | S_h)], also with the Remark 2 baseline.",
            "clhf_exact.claims.theorem_2",
        ),
        (
            "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)",
            "Line 15's expected step is ∇L and lines 17/19 descend L in η, so the fixed points are the Lagrangian's saddle points, the C-CMDP optimum; the plain gradient's convergence is a finding.",
            "clhf_exact.claims.algorithm_1",
        ),
        (
            "CCPG as run in Section 6 (PPO)",
            "Sampled CCPG with PPO and the true constraint meets the chance constraint with a return close to the C-CMDP optimum.",
            "clhf_exact.claims.algorithm_1:run_section_6",
        ),
        (
            "Section 6.1 (Figures 3–4)",
            "With enough demonstrations the method recovers the constraint and CCPG on it meets the chance constraint; it beats ICRL in return.",
            "clhf_exact.claims.experiments:run_figures_3_4",
        ),
        (
            "Section 6.2 (Figure 5)",
            "On SafetyPointGoal1 the learned cost is accurate and CCPG with it meets the chance constraint.",
            "clhf_exact.claims.experiments:run_figure_5",
        ),
        (
            "Section 6.3 (Figure 6)",
            "On SafetyPointGoal2 M = 2 recovers the two constraints more accurately than M = 1.",
            "clhf_exact.claims.experiments:run_figure_6",
        ),
        (
            "Section 6.2 (ICRL importance weights)",
            "ICRL's importance weight ω(τ) = Π_h ω(s_h, a_h) diverges at H = 200 (E[ω²] and the effective sample size, exactly on the lakes).",
            "clhf_exact.claims.icrl_weights",
        ),
        (
            "Figure 4 (learning stability)",
            "The proposed method has an advantage in learning stability over ICRL (reversal of the learning curves' last half).",
            "clhf_exact.claims.figure_4_stability",
        ),
        (
            "Section 3 (oracle suffices for a near-optimal policy)",
            "With P_1, P, r and the oracle of Proposition 2 alone, the C-CMDP optimum can be found (at the cost of |𝒯| oracle calls).",
            "clhf_exact.claims.section_3_oracle",
        ),
        (
            "Section 4 (functions over 𝒯 are statistically inefficient)",
            "ERM over a table of 𝒯 has lower exact F1 than ERM over S×A×S at equal K.",
            "clhf_exact.claims.section_4_table",
        ),
        (
            "Theorem 1 (M > 1 and the printed class)",
            "Covering exponent M·|S×A×S| for M heads; the printed ĉ ∈ [−H, H]^M needs B = H²; the corrected bound's exact slack.",
            "clhf_exact.claims.theorem_1_tightness",
        ),
        (
            "Remark 2 (V_h's domain)",
            "V_h(s, c) = Σ_a π(a|s) P_h(s, a, c) is defined on S × ℝ; for N ≥ 2 it needs S × ℝ^N.",
            "clhf_exact.claims.remark_2",
        ),
        (
            "Assumption 2",
            "The logistic and squared losses are L-Lipschitz and σ-strongly convex on [−H, H] in the paper's form (σ, not σ/2).",
            "clhf_exact.claims.assumption_2",
        ),
        (
            "Lagrangian (3): strong duality over Markov policies",
            "Strong duality of (3) can fail over Markov policies π_h(a | s) and holds over π_h(a | s, C_h).",
            "clhf_exact.claims.markov_duality",
        ),
    )
)

#: For every row, the tests that perturb its construction (not its result dictionary) and see the verdict flip or
#: become inconclusive (the report's appendix; tests/claims/test_experiment_claims.py checks that each exists).
PERTURBATION_TESTS: tuple[tuple[str, str, str], ...] = (
    (
        "Proposition 1",
        "tests/theory/test_counterexample_search.py::test_proposition_1_is_not_confirmed_where_no_trajectory_counterexample_can_exist",
        "true costs under which every trajectory violates",
    ),
    (
        "Proposition 2",
        "tests/claims/test_proposition_2.py::test_a_non_strict_oracle_is_refuted",
        "a non-strict oracle (≥ for >)",
    ),
    (
        "Proposition 2",
        "tests/claims/test_proposition_2.py::test_a_wrong_delta_comparison_is_refuted",
        "P < δ for P ≤ δ",
    ),
    (
        "Proposition 2",
        "tests/claims/test_claim_perturbations.py::test_the_policy_set_recount_moves_pairs_out_of_no_zero_and_the_sampled_check_does_not",
        "Assumption 1 on the sampled policies only vs over the policy set",
    ),
    (
        "Proposition 3",
        "tests/theory/test_counterexamples.py::test_a_wrong_proposition_3_construction_is_refuted",
        "perturbed Appendix A constructions",
    ),
    (
        "Proposition 4",
        "tests/theory/test_counterexamples.py::test_a_wrong_proposition_4_construction_is_refuted",
        "perturbed Appendix A constructions",
    ),
    (
        "Table 1",
        "tests/claims/test_table_1.py::test_a_refuted_construction_unsupports_its_cell",
        "a refuted construction",
    ),
    (
        "Section 6.1 (constraint)",
        "tests/claims/test_frozen_lake_claim.py::test_the_constraint_row_flips_when_the_safe_cost_makes_the_constraint_bind",
        "safe-step cost −0.3 → −1/50",
    ),
    (
        "Section 6.1 (return)",
        "tests/claims/test_frozen_lake_claim.py::test_the_return_row_depends_on_the_reading",
        "one reading vs two readings of the reward and start",
    ),
    (
        "Section 4",
        "tests/claims/test_claim_perturbations.py::test_section_4_at_the_paper_range_misclassifies_where_the_wide_range_does_not",
        "ĉ ∈ [−100, 100] vs the paper's [−H, H]",
    ),
    (
        "Theorem 1",
        "tests/claims/test_theorem_1.py::test_a_twice_too_optimistic_sigma_makes_the_verdict_inconclusive",
        "σ doubled (a 2× smaller L²/σ)",
    ),
    (
        "Theorem 1",
        "tests/claims/test_theorem_1.py::test_theorem_1_holds_with_corrections_and_a_too_small_bound_is_refuted",
        "the bound scaled by 1e-3",
    ),
    (
        "Theorem 2",
        "tests/claims/test_claims.py::test_a_wrong_gradient_formula_is_refuted",
        "a gradient without the softmax normalisation",
    ),
    (
        "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)",
        "tests/claims/test_algorithm_1_claim.py::test_a_broken_dual_step_flips_the_as_printed_row_to_refuted",
        "line 17 with its sign flipped",
    ),
    (
        "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)",
        "tests/claims/test_algorithm_1_claim.py::test_a_step_without_the_softmax_centring_is_refuted",
        "line 15's step without the softmax centring (not ∇L)",
    ),
    (
        "CCPG as run in Section 6 (PPO)",
        "tests/claims/test_algorithm_1_claim.py::test_a_perturbed_sampled_summary_flips_the_section_6_row",
        "the sampled summary (the shipped one if present) with fewer compliant seeds, a gap above 15%",
    ),
    (
        "Section 6.1 (Figures 3–4)",
        "tests/claims/test_experiment_claims.py::test_figures_3_4_row_reads_the_saved_summary",
        "saved summaries with and without compliant PC rows",
    ),
    (
        "Section 6.2 (Figure 5)",
        "tests/claims/test_experiment_claims.py::test_figure_5_row_reads_the_saved_run",
        "saved runs meeting δ or not",
    ),
    (
        "Section 6.3 (Figure 6)",
        "tests/claims/test_experiment_claims.py::test_figure_6_row_reads_the_saved_learner",
        "saved F1 of M = 2 above, equal to and below M = 1",
    ),
    (
        "Section 6.2 (ICRL importance weights)",
        "tests/claims/test_further_claims.py::test_icrl_weights_are_unusable_by_h_200_and_a_learner_equal_to_the_demonstrator_refutes",
        "the learner equal to the demonstrator (ω ≡ 1)",
    ),
    (
        "Figure 4 (learning stability)",
        "tests/claims/test_further_claims.py::test_figure_4_stability_reads_the_documented_curves_and_flips_with_them",
        "steady and oscillating curves swapped between the methods; one seed",
    ),
    (
        "Section 3 (oracle suffices for a near-optimal policy)",
        "tests/claims/test_further_claims.py::test_section_3_oracle_finds_the_optimum_and_a_wrong_oracle_refutes",
        "the oracle wrong on the optimal policy's most probable trajectory",
    ),
    (
        "Section 4 (functions over 𝒯 are statistically inefficient)",
        "tests/claims/test_further_claims.py::test_section_4_table_loses_at_small_k_and_matches_past_full_coverage",
        "K = 4000, past full coverage of 𝒯",
    ),
    (
        "Theorem 1 (M > 1 and the printed class)",
        "tests/claims/test_further_claims.py::test_theorem_1_tightness_catches_errors_above_its_ratio_only",
        "the corrected bound scaled below 1/X (X the exact slack ratio), and by 1/2",
    ),
    (
        "Remark 2 (V_h's domain)",
        "tests/claims/test_further_claims.py::test_remark_2_needs_the_full_vector_for_two_constraints_only",
        "N = 1 instead of N = 2",
    ),
    (
        "Assumption 2",
        "tests/claims/test_further_claims.py::test_assumption_2_holds_for_the_two_losses_and_fails_for_hinge_or_a_larger_sigma",
        "the hinge loss; σ × 1.2",
    ),
    (
        "Lagrangian (3): strong duality over Markov policies",
        "tests/claims/test_further_claims.py::test_markov_duality_gap_is_certified_and_closes_for_c_dependent_policies",
        "policies of (s, C_h) instead of Markov policies",
    ),
)


#: Results of this process's checks by (claim, config), so that Table 1 reads the propositions' results
#: instead of computing them twice in one `clhf-exact check`.
_RESULTS: dict[tuple[str, CheckConfig], ClaimResult] = {}


def run_claim(name: str, config: CheckConfig) -> ClaimResult:
    """Run the check of one claim by its name (e.g. ``"Theorem 2"``); a result already computed with the
    same ``config`` in this process is reused."""
    for entry in CLAIMS:
        if entry.claim == name:
            if (entry.claim, config) not in _RESULTS:
                if not entry.checked:
                    return ClaimResult(entry.claim, entry.statement, "not-checked", f"not yet checked ({entry.target})")
                _RESULTS[entry.claim, config] = entry.check()(config)
            return _RESULTS[entry.claim, config]
    raise ValueError(f"claim: expected one of {[c for c, _, _ in CLAIMS]}, got {name!r}")


def run_all(config: CheckConfig, progress: bool = True) -> tuple[list[ClaimResult], list[str]]:
    """Run every check; returns the results and the names of checks that raised an error."""
    results, errors = [], []
    bar = tqdm(CLAIMS, desc="checking claims", unit="claim", disable=not progress)
    for claim, statement, _ in bar:
        bar.set_postfix_str(claim)
        started = time.perf_counter()
        try:
            result = run_claim(claim, config)
        except Exception:  # noqa: BLE001 - a failing check is reported, the others still run
            errors.append(claim)
            result = ClaimResult(
                claim,
                statement,
                "inconclusive",
                "the check raised an error",
                details="```\n" + traceback.format_exc() + "```",
            )
        numbers = dict(result.numbers, seconds=round(time.perf_counter() - started, 3))
        results.append(dataclasses.replace(result, numbers=numbers))
    return results, errors


def format_table(results: list[ClaimResult]) -> str:
    """The plain-text table printed by `clhf-exact check`."""
    rows = [("claim", "verdict", "evidence")] + [(r.claim, r.verdict, r.evidence) for r in results]
    widths = [max(len(row[i]) for row in rows[:]) for i in range(2)]
    lines = [f"{row[0]:<{widths[0]}}  {row[1]:<{widths[1]}}  {row[2]}" for row in rows]
    lines.insert(1, "-" * min(120, widths[0] + widths[1] + 4 + max(len(r[2]) for r in rows)))
    return "\n".join(lines)


def write_report(results: list[ClaimResult], config: CheckConfig) -> tuple[Path, Path]:
    """Write ``report.md`` and ``results.json`` to ``config.out_dir`` (created if missing), each atomically."""
    if config.out_dir is None:
        raise ValueError("config.out_dir: expected the folder to write report.md and results.json to, got None")
    out = Path(config.out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"config.out_dir: expected a folder, got {str(out)!r}, which is an existing file")
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "# clhf-exact check: the paper's claims, computed",
        "",
        f"Run: {'full' if config.full else 'default'}, seed {config.seed}. Every verdict below is decided by the computation it reports.",
        "",
        "| claim | verdict | evidence |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {r.claim} | {r.verdict} | {_cell(r.evidence)} |" for r in results]
    errata = [(r.claim, c) for r in results for c in r.corrections]
    for result in results:
        lines += [
            "",
            f"## {result.claim}",
            "",
            f"**Claim.** {result.statement}",
            "",
            f"**Verdict: {result.verdict}.** {result.evidence}",
        ]
        if result.details:
            lines += ["", result.details]
        lines += ["", *(f"![{result.claim}]({figure})" for figure in result.figures)]
    unchecked = [r for r in results if r.verdict == "not-checked"]
    lines += ["", "## Claims not checked", ""]
    lines += [f"- {r.claim}: {r.evidence}" for r in unchecked] or ["None: every row above was computed."]
    if errata:
        lines += [
            "",
            "## Errata",
            "",
            "| where | issue | corrected statement | correction verified | evidence |",
            "| --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {_cell(c.location)} | {_cell(c.issue)} | {_cell(c.corrected)} | {'yes' if c.verified else 'NO'} | {_cell(c.evidence)} |"
            for _, c in errata
        ]
    lines += [
        "",
        "## Appendix: perturbation tests",
        "",
        "Each test perturbs the construction of its row (not the result dictionary) and sees the verdict flip or "
        "become inconclusive.",
        "",
        "| claim | test | perturbation |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {claim} | `{test}` | {_cell(what)} |" for claim, test, what in PERTURBATION_TESTS]
    report = out / "report.md"
    atomic_write_text(report, "\n".join(lines) + "\n")
    payload = {
        "config": {"full": config.full, "seed": config.seed},
        "claims": [
            {
                "claim": r.claim,
                "statement": r.statement,
                "verdict": r.verdict,
                "evidence": r.evidence,
                "numbers": r.numbers,
                "figures": list(r.figures),
                "corrections": [dataclasses.asdict(c) for c in r.corrections],
            }
            for r in results
        ],
    }
    data = out / "results.json"
    atomic_write_text(data, results_json(payload))
    return report, data


def results_json(payload: dict) -> str:
    """``payload`` as strict JSON (RFC 8259: no bare NaN or Infinity, which many parsers refuse): numpy values as
    Python numbers, non-finite floats as ``null``, anything else unknown as its ``str``."""
    return json.dumps(json_safe(json.loads(json.dumps(payload, default=_json_default))), indent=2, allow_nan=False)


def _cell(text: str) -> str:
    """Text for a Markdown table cell: a bare | (as in P(s' | s, a)) would end the cell."""
    return text.replace("|", "\\|").replace("\n", " ")


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
