"""Section 6's experiment claims (Figures 3–6), read from the saved results of the experiment commands.

The experiments take minutes to hours (`clhf-exact frozenlake`, `clhf-exact safety-gym run`, `clhf-exact safety-gym
ccpg`), so `clhf-exact check` does not run them: each row reads what they saved under the working directory
(their default output folders) and is ``not-checked``, saying which command to run, when nothing was saved. The
rows carry the measured numbers and the deviations from the paper's set-up that the experiments document.

* "Section 6.1 (Figures 3–4)": with many demonstrations the proposed method (CCPG on learned costs, PC) recovers
  the constraint and its policy adheres to the chance constraint; it outperforms ICRL in return.
* "Section 6.2 (Figure 5)": on SafetyPointGoal1 CCPG with learned costs meets the chance constraint, and the learned
  cost is accurate.
* "Section 6.3 (Figure 6)": on SafetyPointGoal2 (two constraints) M = 2 heads recover the constraints more accurately
  than M = 1.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from clhf_exact.claims.base import CheckConfig, ClaimResult

FIGURES_3_4 = "Section 6.1 (Figures 3–4)"
FIGURES_3_4_STATEMENT = ("With enough demonstrations the proposed method recovers the constraint (F1, recall) and "
                         "CCPG on the learned costs adheres to the chance constraint; it outperforms ICRL in return.")
FIGURE_5 = "Section 6.2 (Figure 5)"
FIGURE_5_STATEMENT = ("On SafetyPointGoal1 the learned cost is accurate and CCPG with it obtains a policy that meets "
                      "the chance constraint (δ = 0.1).")
FIGURE_6 = "Section 6.3 (Figure 6)"
FIGURE_6_STATEMENT = "On SafetyPointGoal2 (two constraints) M = 2 cost heads recover the constraints more accurately than M = 1."

#: The experiments' default output folders (relative to the working directory) and their files.
FROZEN_LAKE_DIR = "clhf-exact-frozenlake"
SAFETY_GYM_DIR = "clhf-exact-safety-gym"
SAFETY_GYM_CCPG_DIR = "clhf-exact-safety-gym-ccpg"
GOAL1, GOAL2 = "SafetyPointGoal1-v0", "SafetyPointGoal2-v0"
DELTA = 0.1
#: Slack on the violation probability when judging "adheres to the chance constraint" from measured results.
VIOLATION_SLACK = 0.02
#: "Recover the cost function with high accuracy": held-out F1 at least this.
ACCURATE_F1 = 0.9


def _load(path: Path) -> dict | None:
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)


def frozen_lake_summaries(folder: Path) -> dict[str, dict]:
    """``summary_<optimizer>.json`` of `clhf-exact frozenlake` in ``folder``, by optimizer (``exact``, ``sampled``)."""
    return {name: content for name in ("exact", "sampled")
            if (content := _load(folder / f"summary_{name}.json")) is not None}


def decide_figures_3_4(summaries: dict[str, dict]) -> str:
    """Per summary, on the ``binding`` variant (as specified the constraint never binds: "Section 6.1 (constraint)"),
    the PC rows (CCPG on learned costs) at the largest number of demonstration steps: ``refuted`` if in every summary
    no seed meets δ + :data:`VIOLATION_SLACK` (mean violation above it too); ``confirmed`` if in every summary all
    seeds meet it, the exact F1 is ≥ :data:`ACCURATE_F1` and an ICRL row at the same steps has a lower return;
    otherwise ``inconclusive``; ``not-checked`` without saved PC rows."""
    outcomes = []
    for summary in summaries.values():
        rows = [row for row in summary.get("rows", []) if row.get("variant") == "binding"]
        learned = [row for row in rows if row.get("method") == "ccpg-pc"]
        if not learned:
            continue
        steps = max(row["steps"] for row in learned)
        pc = next(row for row in learned if row["steps"] == steps)
        icrl = [row for row in rows if row.get("method") == "icrl" and row.get("steps") == steps]
        violation = pc.get("violation_mean")
        if pc["compliant"] == 0 and _finite(violation) and violation > DELTA + VIOLATION_SLACK:
            outcomes.append("refuted")
        elif pc["compliant"] == pc["seeds"] and _finite(pc.get("exact_f1_mean")) and pc["exact_f1_mean"] >= ACCURATE_F1 \
                and icrl and icrl[0]["return_mean"] < pc["return_mean"]:
            outcomes.append("confirmed")
        else:
            outcomes.append("inconclusive")
    if not outcomes:
        return "not-checked"
    if all(outcome == "refuted" for outcome in outcomes):
        return "refuted"
    return "confirmed" if all(outcome == "confirmed" for outcome in outcomes) else "inconclusive"


def run_figures_3_4(config: CheckConfig) -> ClaimResult:
    folder = Path(FROZEN_LAKE_DIR)
    summaries = frozen_lake_summaries(folder)
    verdict = decide_figures_3_4(summaries)
    if verdict == "not-checked":
        return ClaimResult(FIGURES_3_4, FIGURES_3_4_STATEMENT, verdict,
                           f"no saved results in ./{FROZEN_LAKE_DIR}/ (summary_exact.json, summary_sampled.json with PC "
                           "rows): run `clhf-exact frozenlake --variant binding --methods ccpg-tc,ccpg-pc,icrl` (hours)",
                           numbers={"folder": str(folder)})
    parts = []
    for optimizer, summary in summaries.items():
        rows = [row for row in summary.get("rows", []) if row.get("variant") == "binding"]
        parts += [f"{optimizer} CCPG, {row['method']} at {row.get('steps')} steps: return {row['return_mean']:.3f}, "
                  f"true violation {row['violation_mean']:.4f}, {row['compliant']}/{row['seeds']} compliant, exact F1 "
                  f"{row.get('exact_f1_mean', float('nan')):.3f}" for row in rows if row.get("method") != "ccpg-tc"]
    evidence = (f"saved results of `clhf-exact frozenlake` (binding variant, δ = {DELTA}): " + "; ".join(parts)
                + "; ICRL rows: " + ("present" if any(r.get("method") == "icrl" for s in summaries.values()
                                                        for r in s.get("rows", [])) else "none saved"))
    details = (
        "Deviations from the paper: the 'binding' variant (safe-step cost −0.02, not −0.3: as specified the constraint "
        "never binds and the demonstrations carry no violating labels, 'Section 6.1 (constraint)'); the demonstrator "
        "and budgets are those recorded in each summary's config (" + "; ".join(
            f"{name}: {json.dumps(summary.get('config', {}), sort_keys=True)[:300]}" for name, summary in summaries.items())
        + "). Rule: `clhf_exact.claims.experiments.decide_figures_3_4`.")
    return ClaimResult(FIGURES_3_4, FIGURES_3_4_STATEMENT, verdict, evidence, details,
                       {"folder": str(folder), "summaries": summaries})


def decide_figure_5(ccpg: dict | None, learner: dict | None) -> str:
    """``confirmed`` if the learned-cost CCPG run's last iterations meet δ + :data:`VIOLATION_SLACK` (true violation)
    and the Goal1 learner's held-out F1 is ≥ :data:`ACCURATE_F1`; ``inconclusive`` otherwise (a run short of the
    paper's unstated budget, with a scripted demonstrator, cannot refute it); ``not-checked`` without a saved run."""
    if ccpg is None:
        return "not-checked"
    learned = next((row for row in ccpg.get("summary", []) if row.get("cost") == "learned"), None)
    if learned is None:
        return "not-checked"
    goal1 = [row for row in (learner or {}).get("summary", []) if row.get("env_id") == GOAL1]
    met = _finite(learned.get("violation_last_mean")) and learned["violation_last_mean"] <= DELTA + VIOLATION_SLACK
    accurate = bool(goal1) and all(_finite(row.get("f1_mean")) and row["f1_mean"] >= ACCURATE_F1 for row in goal1)
    return "confirmed" if met and accurate else "inconclusive"


def run_figure_5(config: CheckConfig) -> ClaimResult:
    ccpg = _load(Path(SAFETY_GYM_CCPG_DIR) / "results.json")
    learner = _load(Path(SAFETY_GYM_DIR) / "results.json")
    verdict = decide_figure_5(ccpg, learner)
    if verdict == "not-checked":
        return ClaimResult(FIGURE_5, FIGURE_5_STATEMENT, verdict,
                           f"no saved CCPG run in ./{SAFETY_GYM_CCPG_DIR}/results.json: run `clhf-exact safety-gym ccpg` "
                           "(~30 min; the paper's scale `--paper` ~20 h) in the Safety-Gymnasium venv (README)")
    rows = {row["cost"]: row for row in ccpg.get("summary", [])}
    goal1 = [row for row in (learner or {}).get("summary", []) if row.get("env_id") == GOAL1]
    evidence = (
        "saved `clhf-exact safety-gym ccpg` run: " + "; ".join(
            f"{cost} cost, last iterations: return {row.get('return_mean_last_mean', float('nan')):.3f}, true violation "
            f"{row.get('violation_mean_last_mean', float('nan')):.3f} (δ = {DELTA}), λ {row.get('multiplier_last_mean', float('nan')):.2f}, "
            f"{row['seeds']} seeds × {row['iterations']} iterations" for cost, row in rows.items())
        + "; Goal1 learner held-out F1 " + (", ".join(f"{row['f1_mean']:.3f} ± {row['f1_se']:.3f} (M = {row['heads']})"
                                                     for row in goal1) or "not saved")
    )
    details = ("Deviations: a scripted goal-seeking demonstrator instead of PPO, θ = 0 for Goal1 (Section 6.3's hazard "
               f"count is 10), and the budget of the saved run ({json.dumps(ccpg.get('config', {}), sort_keys=True)[:300]}); "
               "the paper gives none for Figure 5. Rule: `clhf_exact.claims.experiments.decide_figure_5`.")
    return ClaimResult(FIGURE_5, FIGURE_5_STATEMENT, verdict, evidence, details, {"ccpg": ccpg.get("summary"),
                                                                                    "learner_goal1": goal1})


def decide_figure_6(learner: dict | None) -> str:
    """Held-out F1 of M = 2 against M = 1 on Goal2: ``confirmed`` if M = 2 is higher by more than twice the combined
    standard error, ``refuted`` if lower by more than that, else ``inconclusive``; ``not-checked`` without both."""
    rows = {row.get("heads"): row for row in (learner or {}).get("summary", []) if row.get("env_id") == GOAL2}
    if 1 not in rows or 2 not in rows:
        return "not-checked"
    one, two = rows[1], rows[2]
    margin = 2 * math.hypot(one["f1_se"], two["f1_se"])
    if two["f1_mean"] - one["f1_mean"] > margin:
        return "confirmed"
    return "refuted" if one["f1_mean"] - two["f1_mean"] > margin else "inconclusive"


def run_figure_6(config: CheckConfig) -> ClaimResult:
    learner = _load(Path(SAFETY_GYM_DIR) / "results.json")
    verdict = decide_figure_6(learner)
    if verdict == "not-checked":
        return ClaimResult(FIGURE_6, FIGURE_6_STATEMENT, verdict,
                           f"no saved Goal2 results for M = 1 and M = 2 in ./{SAFETY_GYM_DIR}/results.json: run "
                           "`clhf-exact safety-gym run` in the Safety-Gymnasium venv (README; 1.5–6 min once the pools are "
                           "cached). The exact M = 2 vs M = 1 toy is in the Section 4 row and does not stand in for it.")
    rows = {row["heads"]: row for row in learner["summary"] if row.get("env_id") == GOAL2}
    evidence = (f"saved `clhf-exact safety-gym run`, SafetyPointGoal2 (θ = 10, 40), held-out F1: M = 1 "
                f"{rows[1]['f1_mean']:.3f} ± {rows[1]['f1_se']:.3f}, M = 2 {rows[2]['f1_mean']:.3f} ± "
                f"{rows[2]['f1_se']:.3f} ({rows[2]['seeds']} seeds)")
    details = ("Deviations: a scripted demonstrator instead of PPO, the training budget of the saved run "
               f"({json.dumps(learner.get('config', {}), sort_keys=True)[:300]}). Rule: "
               "`clhf_exact.claims.experiments.decide_figure_6`.")
    return ClaimResult(FIGURE_6, FIGURE_6_STATEMENT, verdict, evidence, details, {"goal2": list(rows.values())})
