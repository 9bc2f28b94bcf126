"""Section 6's experiment claims (Figures 3–6), decided only by saved runs that can decide them.

The experiments take minutes to days (`clhf-exact frozenlake`, `clhf-exact safety-gym run`, `clhf-exact safety-gym
ccpg`), so `clhf-exact check` does not run them. Each row declares a :class:`~clhf_exact.claims.evidence.Minimum`
(the paper's setting or this project's documented reading of it, written into the row) and reads, through
:mod:`clhf_exact.claims.evidence`, the package's shipped evidence and the user's results folders (``--results DIR``;
by default the experiments' output folders under the working directory). Only a run with provenance, not a smoke run,
whose budget meets the minimum decides; everything else found is listed as "not evidence". The row names the run that
decided it (file, budget, version, config hash); a user's run meeting the minimum overrides the shipped one, and the
row shows both when they disagree.

* "Section 6.1 (Figures 3–4)": with many demonstrations the proposed method (CCPG on learned costs, PC) recovers the
  constraint and its policy adheres to the chance constraint; it outperforms ICRL in return.
* "Section 6.2 (Figure 5)": on SafetyPointGoal1 CCPG with learned costs meets the chance constraint, and the learned
  cost is accurate.
* "Section 6.3 (Figure 6)": on SafetyPointGoal2 (two constraints) M = 2 heads recover the constraints more accurately
  than M = 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.claims.evidence import Decision, Minimum, Run, decide, default_folders, gather

FIGURES_3_4 = "Section 6.1 (Figures 3–4)"
FIGURES_3_4_STATEMENT = (
    "With enough demonstrations the proposed method recovers the constraint (F1, recall) and "
    "CCPG on the learned costs adheres to the chance constraint; it outperforms ICRL in return."
)
FIGURE_5 = "Section 6.2 (Figure 5)"
FIGURE_5_STATEMENT = (
    "On SafetyPointGoal1 the learned cost is accurate and CCPG with it obtains a policy that meets "
    "the chance constraint (δ = 0.1)."
)
FIGURE_6 = "Section 6.3 (Figure 6)"
FIGURE_6_STATEMENT = (
    "On SafetyPointGoal2 (two constraints) M = 2 cost heads recover the constraints more accurately than M = 1."
)

#: The experiments' default output folders (relative to the working directory).
FROZEN_LAKE_DIR = "clhf-exact-frozenlake"
SAFETY_GYM_DIR = "clhf-exact-safety-gym"
SAFETY_GYM_CCPG_DIR = "clhf-exact-safety-gym-ccpg"
DEFAULT_DIRS = (FROZEN_LAKE_DIR, SAFETY_GYM_DIR, SAFETY_GYM_CCPG_DIR)
GOAL1, GOAL2 = "SafetyPointGoal1-v0", "SafetyPointGoal2-v0"
DELTA = 0.1
#: Slack on the violation probability when judging "adheres to the chance constraint" from measured results.
VIOLATION_SLACK = 0.02
#: "Recover the cost function with high accuracy": F1 at least this.
ACCURATE_F1 = 0.9
#: "Within reach of the optimum": the largest relative gap of the PC return to the exact C-CMDP optimum.
GAP_TOLERANCE = 0.15
#: Section 6.2's "23,000 expert data": demonstration steps for the cost learner.
PAPER_TRAIN_STEPS = 23_000

FROZEN_LAKE_MINIMUM = Minimum(
    "frozenlake",
    at_least={"min_seeds": 5, "max_steps": 50_000, "iterations": 200},
    equal={"horizon": 50},
    contains={"variants": "binding", "methods": "ccpg-pc"},
    reading="Section 6: H = 50 and five seeds; 50,000 demonstration steps, the largest size of the experiment's "
    "default sweep, as the paper's 'high number of expert demonstrations' (its colour bar is unreadable); the "
    "binding variant, because as specified the constraint never binds (row 'Section 6.1 (constraint)'); "
    "200 CCPG iterations, the experiment's default",
)


def results_folders(config: CheckConfig) -> tuple[Path, ...]:
    return config.results if config.results is not None else default_folders(DEFAULT_DIRS)


def _searched(config: CheckConfig, decision: Decision) -> str:
    where = ", ".join(decision.gathered.searched)
    if config.results is None:
        where += " (the working folder's default experiment folders are read because no --results was given)"
    return where


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def provenance_numbers(decision: Decision, minimum: Minimum) -> dict[str, Any]:
    """The JSON-safe record of which runs were found and which decided."""

    def entry(run: Run, verdict: str | None = None) -> dict:
        record = run.provenance
        out = {
            "source": run.source,
            "status": run.status,
            "budget": dict(minimum.budget(run.content)),
            "version": record["version"],
            "config_hash": record["config_hash"],
            "created": record.get("created"),
        }
        if verdict is not None:
            out["verdict"] = verdict
        if run.reason:
            out["reason"] = run.reason
        return out

    return {
        "minimum": minimum.describe(),
        "decided_by": decision.decided_by.source if decision.decided_by is not None else None,
        "evidence": [entry(run, verdict) for run, verdict in decision.verdicts],
        "not_evidence": [entry(run) for run in decision.gathered.not_evidence],
        "unreadable": [{"source": source, "reason": reason} for source, reason in decision.gathered.unreadable],
        "searched": list(decision.gathered.searched),
    }


def provenance_paragraph(decision: Decision, minimum: Minimum, config: CheckConfig) -> str:
    """The details' provenance paragraph: minimum, deciding run, disagreements, what is not evidence, where it looked."""
    text = [f"Minimum that may decide: {minimum.describe()}."]
    if decision.decided_by is not None:
        text.append(f"Decided by {decision.decided_by.describe(minimum)}.")
    for run, verdict in decision.disagreements:
        text.append(f"Another run meeting the minimum disagrees: {run.describe(minimum)} gives **{verdict}**.")
    listing = decision.gathered.listing(minimum)
    if listing:
        text.append(f"Not evidence: {listing}.")
    text.append(f"Searched: {_searched(config, decision)}.")
    return " ".join(text)


def undecided_result(
    claim: str, statement: str, decision: Decision, minimum: Minimum, config: CheckConfig, command: str
) -> ClaimResult:
    """The row when no run meets the minimum: ``inconclusive`` stating the budget reached, or ``not-checked``."""
    below = [run for run in decision.gathered.not_evidence if run.status == "below-minimum"]
    if below:
        evidence = "no run meets the minimum; the largest found cannot decide: " + "; ".join(
            f"{run.source} ({run.reason})" for run in below
        )
    else:
        evidence = f"no saved run meets the minimum ({minimum.describe(reading=False)}): run `{command}`"
    return ClaimResult(
        claim,
        statement,
        decision.verdict,
        evidence,
        provenance_paragraph(decision, minimum, config),
        {"provenance": provenance_numbers(decision, minimum)},
    )


# ----------------------------------------------------------------------------------------------------------------
# Figures 3–4


def figures_3_4_numbers(summary: Mapping[str, Any]) -> dict[str, Any]:
    """From one ``summary_<optimizer>.json`` (binding variant): the TC rows, and the PC and ICRL rows at the largest
    number of demonstration steps with PC rows."""
    rows = [row for row in summary.get("rows", []) if row.get("variant") == "binding"]
    learned = [row for row in rows if row.get("method") == "ccpg-pc"]
    steps = max((row["steps"] for row in learned), default=None)
    pick = lambda method: next((row for row in rows if row.get("method") == method and row.get("steps") == steps), None)  # noqa: E731
    return {
        "optimizer": summary.get("optimizer"),
        "steps": steps,
        "pc": pick("ccpg-pc"),
        "icrl": pick("icrl"),
        "tc": [row for row in rows if row.get("method") == "ccpg-tc"],
    }


def decide_figures_3_4(summary: Mapping[str, Any]) -> str:
    """One summary's verdict, on the binding variant at the largest demonstration size with PC rows.

    ``refuted``: no PC seed meets δ and the PC mean true violation exceeds δ + :data:`VIOLATION_SLACK`.
    ``confirmed``: every TC seed meets δ; the PC mean true violation is ≤ δ + slack; the PC exact F1 is ≥
    :data:`ACCURATE_F1`; the PC gap to the exact optimum is ≤ :data:`GAP_TOLERANCE`; and an ICRL row at the same size
    has a lower return. Otherwise ``inconclusive`` (an ICRL row absent included: "outperforms ICRL" is unanswered).
    """
    numbers = figures_3_4_numbers(summary)
    pc, icrl, tc = numbers["pc"], numbers["icrl"], numbers["tc"]
    if pc is None:
        return "not-checked"
    violation = pc.get("violation_mean")
    if pc["compliant"] == 0 and _finite(violation) and violation > DELTA + VIOLATION_SLACK:
        return "refuted"
    met = _finite(violation) and violation <= DELTA + VIOLATION_SLACK
    tc_met = bool(tc) and all(row["compliant"] == row["seeds"] for row in tc)
    accurate = _finite(pc.get("exact_f1_mean")) and pc["exact_f1_mean"] >= ACCURATE_F1
    close = _finite(pc.get("gap_mean")) and pc["gap_mean"] <= GAP_TOLERANCE
    beats_icrl = icrl is not None and _finite(icrl.get("return_mean")) and icrl["return_mean"] < pc["return_mean"]
    return "confirmed" if met and tc_met and accurate and close and beats_icrl else "inconclusive"


def _cell(row: Mapping | None, key: str, digits: int = 3) -> str:
    if row is None or not _finite(row.get(f"{key}_mean")):
        return "—"
    se = row.get(f"{key}_se")
    return f"{row[f'{key}_mean']:.{digits}f}" + (f" ± {se:.{digits}f}" if _finite(se) else "")


def _describe_3_4(summary: Mapping[str, Any]) -> str:
    numbers = figures_3_4_numbers(summary)
    pc, icrl, tc = numbers["pc"], numbers["icrl"], numbers["tc"]
    parts = [f"{numbers['optimizer']} CCPG"]
    if tc:
        parts.append(
            "TC "
            + ", ".join(
                f"return {_cell(row, 'return')}, gap {_cell(row, 'gap')}, true violation "
                f"{_cell(row, 'violation', 4)}, {row['compliant']}/{row['seeds']} compliant"
                for row in tc
            )
        )
    if pc is not None:
        parts.append(
            f"PC at {pc['steps']:,} steps: return {_cell(pc, 'return')}, gap {_cell(pc, 'gap')}, true "
            f"violation {_cell(pc, 'violation', 4)}, {pc['compliant']}/{pc['seeds']} compliant, exact F1 "
            f"{_cell(pc, 'exact_f1')}"
        )
    parts.append(
        f"ICRL at {numbers['steps']:,} steps: return {_cell(icrl, 'return')}, true violation "
        f"{_cell(icrl, 'violation', 4)}"
        if icrl is not None
        else "no ICRL row at that size"
    )
    return "; ".join(parts)


def run_figures_3_4(config: CheckConfig) -> ClaimResult:
    minimum = FROZEN_LAKE_MINIMUM
    gathered = gather(minimum, results_folders(config), shipped=config.shipped_evidence)
    # The paper ran CCPG with PPO: among shipped runs the sampled one decides, the exact twin is a finding beside it.
    decision = decide(gathered, decide_figures_3_4, prefer=lambda run: run.content.get("optimizer") != "sampled")
    if decision.decided_by is None:
        return undecided_result(
            FIGURES_3_4,
            FIGURES_3_4_STATEMENT,
            decision,
            minimum,
            config,
            "clhf-exact frozenlake --variant binding --methods ccpg-tc,ccpg-pc,icrl --steps 5000,50000 "
            "--optimizer sampled (hours)",
        )
    evidence = f"{_describe_3_4(decision.decided_by.content)} (δ = {DELTA}; {decision.decided_by.source})"
    others = [f"{run.source}: {_describe_3_4(run.content)} → {verdict}" for run, verdict in decision.verdicts[1:]]
    details = (
        "Rule (`clhf_exact.claims.experiments.decide_figures_3_4`): refuted if no PC seed meets δ and the PC mean true "
        f"violation exceeds δ + {VIOLATION_SLACK}; confirmed if every TC seed meets δ, the PC mean true violation is "
        f"≤ δ + {VIOLATION_SLACK}, its exact F1 ≥ {ACCURATE_F1}, its gap to the exact C-CMDP optimum ≤ "
        f"{GAP_TOLERANCE:.0%} and ICRL's return at the same size is lower; otherwise inconclusive. Returns and "
        "violations are exact (the policy evaluated on the joint cost-augmented state); mean ± SE over seeds. "
        + ("Other runs meeting the minimum: " + "; ".join(others) + ". " if others else "")
        + "Deviations from the paper: the binding variant (safe-step cost −0.02), the demonstrator of each run's "
        "config. " + provenance_paragraph(decision, minimum, config)
    )
    summaries = {
        run.source: {"verdict": verdict, **figures_3_4_numbers(run.content)} for run, verdict in decision.verdicts
    }
    return ClaimResult(
        FIGURES_3_4,
        FIGURES_3_4_STATEMENT,
        decision.verdict,
        evidence,
        details,
        {"summaries": summaries, "provenance": provenance_numbers(decision, minimum)},
    )


# ----------------------------------------------------------------------------------------------------------------
# Figure 5


#: Figure 5's reading of the paper's budget: ``--paper``, 500 iterations × 16 episodes × H = 200 per run.
PAPER_ENV_STEPS = 500 * 16 * 200
FIGURE_5_MINIMUM = Minimum(
    "safety-gym-ccpg",
    at_least={"env_steps_per_run": PAPER_ENV_STEPS, "seeds_learned": 3, "seeds_true": 3},
    equal={"env_id": GOAL1, "horizon": 200},
    reading="Section 6.2: SafetyPointGoal1, H = 200; the paper gives no budget for Figure 5, read as `--paper`, 500 "
    "iterations × 16 episodes × H = 200 = 1.6·10⁶ simulator steps per run; ≥ 3 finished seeds per cost",
    budget_of=lambda content: ccpg_budget(content),
)
#: λ has converged when the mean of its last :data:`CONVERGENCE_FRACTION` of iterations differs from the mean of the
#: window before by at most :data:`CONVERGENCE_TOLERANCE` relative (or both windows are below 1e-3: λ stays at 0).
CONVERGENCE_FRACTION = 0.1
CONVERGENCE_TOLERANCE = 0.1


def ccpg_budget(content: Mapping[str, Any]) -> dict[str, Any]:
    """The flat budget of a Safety-Gymnasium CCPG results file: env, horizon, steps per run and finished seeds per
    cost (``provenance.budget`` holds them)."""
    budget = dict(content["provenance"]["budget"])
    runs = ccpg_runs(content)
    for cost in ("learned", "true"):
        budget.setdefault(f"seeds_{cost}", sum(1 for run in runs if run["cost"] == cost and run["finished"]))
    return budget


def ccpg_runs(content: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The per-run curves of a CCPG results file: ``cost``, ``seed``, ``finished`` and per-iteration lists
    ``violation`` (true violation estimated from the iteration's episodes), ``multiplier`` (λ), ``return`` and
    ``f1`` (of the learned prediction on the policy's own episodes; absent for the true cost)."""
    return [dict(run) for run in content.get("runs", [])]


def lambda_converged(multiplier: Sequence[float]) -> bool:
    """Whether λ's trajectory has settled (see :data:`CONVERGENCE_TOLERANCE`)."""
    values = np.asarray(multiplier, dtype=float)
    window = max(1, int(round(CONVERGENCE_FRACTION * values.size)))
    if values.size < 2 * window or not np.all(np.isfinite(values)):
        return False
    last, before = values[-window:].mean(), values[-2 * window : -window].mean()
    if max(abs(last), abs(before)) < 1e-3:
        return True
    return abs(last - before) <= CONVERGENCE_TOLERANCE * max(abs(last), abs(before))


def figure_5_numbers(content: Mapping[str, Any], *, finished_only: bool = True) -> dict[str, Any]:
    """Per cost: the final true violation (mean over each finished seed's last :data:`CONVERGENCE_FRACTION` of
    iterations, then mean ± SE over seeds), the final return, λ and whether it converged in every seed, and the F1 of
    the learned prediction on the policy's own episodes over the same window. With ``finished_only`` false, runs still
    in progress count too ("final" is then their latest window, and ``iterations`` says how far each got)."""
    out: dict[str, Any] = {}
    for cost in ("learned", "true"):
        runs = [run for run in ccpg_runs(content) if run["cost"] == cost and (run["finished"] or not finished_only)]
        finals: dict[str, list[float]] = {"violation": [], "return": [], "multiplier": [], "f1": []}
        converged = []
        for run in runs:
            size = len(run["violation"])
            window = max(1, int(round(CONVERGENCE_FRACTION * size)))
            for key in finals:
                values = [v for v in run.get(key, [])[-window:] if _finite(v)]
                if values:
                    finals[key].append(float(np.mean(values)))
            converged.append(lambda_converged(run["multiplier"]))
        summary = {
            "seeds": len(runs),
            "lambda_converged": bool(runs) and all(converged),
            "lambda_converged_seeds": int(sum(converged)),
            "iterations": [len(run["violation"]) for run in runs],
        }
        for key, values in finals.items():
            summary[f"{key}_mean"] = float(np.mean(values)) if values else math.nan
            summary[f"{key}_se"] = (
                float(np.std(values, ddof=1) / math.sqrt(len(values))) if len(values) > 1 else math.nan
            )
        out[cost] = summary
    return out


def decide_figure_5(content: Mapping[str, Any]) -> str:
    """``refuted`` if, with the learned cost, the final true violation's 95% lower bound (mean − 1.96 SE over seeds)
    exceeds δ + :data:`VIOLATION_SLACK` and λ has converged in every seed (:func:`lambda_converged`): the constraint is
    not met although the multiplier has settled. ``confirmed`` if the learned-cost mean final violation is ≤ δ + slack
    and the learned prediction's F1 on the policy's own episodes is ≥ :data:`ACCURATE_F1`. Otherwise ``inconclusive``
    (e.g. λ still moving)."""
    learned = figure_5_numbers(content)["learned"]
    violation, se = learned["violation_mean"], learned["violation_se"]
    if not _finite(violation):
        return "inconclusive"
    lower = violation - 1.96 * (se if _finite(se) else 0.0)
    if lower > DELTA + VIOLATION_SLACK and learned["lambda_converged"]:
        return "refuted"
    accurate = _finite(learned["f1_mean"]) and learned["f1_mean"] >= ACCURATE_F1
    return "confirmed" if violation <= DELTA + VIOLATION_SLACK and accurate else "inconclusive"


def _describe_5(content: Mapping[str, Any], *, finished_only: bool = True) -> str:
    numbers = figure_5_numbers(content, finished_only=finished_only)
    parts = []
    for cost, row in numbers.items():
        if row["seeds"]:
            done = "" if finished_only else f", iterations done {row['iterations']}"
            parts.append(
                f"{cost} cost ({row['seeds']} seeds{done}): last-window true violation {_cell(row, 'violation')}, return "
                f"{_cell(row, 'return')}, λ {_cell(row, 'multiplier', 2)} (converged in "
                f"{row['lambda_converged_seeds']}/{row['seeds']} seeds)"
                + (f", F1 on the policy's episodes {_cell(row, 'f1')}" if cost == "learned" else "")
            )
    return "; ".join(parts)


#: The Goal1 cost learner whose held-out F1 on demonstrations is shown beside Figure 5 (it does not decide the row:
#: Figure 5's F1 is on the policy's own episodes).
GOAL1_LEARNER_MINIMUM = Minimum(
    "safety-gym-learner",
    at_least={"train_steps": PAPER_TRAIN_STEPS, "seeds": 10},
    equal={"env_id": GOAL1},
    reading="Section 6.2's 23,000 demonstration steps, ≥ 10 seeds",
    budget_of=lambda content: learner_budget(content, GOAL1),
)


def goal1_learner(config: CheckConfig) -> str:
    """The Goal1 learner's held-out F1 on demonstrations (mean ± SE over seeds) from a run meeting
    :data:`GOAL1_LEARNER_MINIMUM`, with its source; or why there is none."""
    gathered = gather(
        GOAL1_LEARNER_MINIMUM,
        results_folders(config),
        shipped=config.shipped_evidence,
        accept=lambda content: any(row.get("env_id") == GOAL1 for row in content.get("summary", [])),
    )
    if not gathered.evidence:
        return "no Goal1 learner run meets its minimum (23,000 steps, ≥ 10 seeds)"
    run = gathered.evidence[0]
    row = next(row for row in run.content["summary"] if row.get("env_id") == GOAL1)
    return (
        f"the learned cost's held-out F1 on demonstrations is {row['f1_mean']:.3f} ± {row['f1_se']:.3f} "
        f"({row['seeds']} seeds, {run.source})"
    )


def run_figure_5(config: CheckConfig) -> ClaimResult:
    minimum = FIGURE_5_MINIMUM
    gathered = gather(minimum, results_folders(config), shipped=config.shipped_evidence)
    decision = decide(gathered, decide_figure_5)
    learner = goal1_learner(config)
    if decision.decided_by is None:
        result = undecided_result(
            FIGURE_5,
            FIGURE_5_STATEMENT,
            decision,
            minimum,
            config,
            "clhf-exact safety-gym ccpg --paper (resumable; ~hours) in the Safety-Gymnasium venv",
        )
        below = [run for run in decision.gathered.not_evidence if run.status == "below-minimum"]
        if below:
            at_budget = _describe_5(below[0].content, finished_only=False) or "no iteration yet"
            result = ClaimResult(
                result.claim,
                result.statement,
                result.verdict,
                result.evidence
                + ". At that budget (runs in progress included): "
                + at_budget
                + f"; beside it, {learner}",
                result.details,
                {**result.numbers, "at_budget": figure_5_numbers(below[0].content, finished_only=False)},
            )
        return result
    content = decision.decided_by.content
    budget = minimum.budget(content)
    evidence = (
        f"{_describe_5(content)} (δ = {DELTA}; {budget.get('env_steps_per_run'):,} steps per run); beside it, {learner}"
    )
    details = (
        "Rule (`clhf_exact.claims.experiments.decide_figure_5`): final = mean over each seed's last "
        f"{CONVERGENCE_FRACTION:.0%} of iterations; λ converged when the mean of that window differs from the window "
        f"before by ≤ {CONVERGENCE_TOLERANCE:.0%}; refuted if the learned-cost final true violation's 95% lower bound "
        f"exceeds δ + {VIOLATION_SLACK} with λ converged in every seed, confirmed if its mean is ≤ δ + "
        f"{VIOLATION_SLACK} and the learned prediction's F1 on the policy's own episodes ≥ {ACCURATE_F1}, otherwise "
        "inconclusive. Deviations: a scripted goal-seeking demonstrator instead of PPO; θ = 0 for Goal1 (one hazard "
        "step violates; the paper gives no count). " + provenance_paragraph(decision, minimum, config)
    )
    numbers = {
        "env_steps_per_run": budget.get("env_steps_per_run"),
        "seeds": {cost: budget.get(f"seeds_{cost}") for cost in ("learned", "true")},
        **figure_5_numbers(content),
        "provenance": provenance_numbers(decision, minimum),
    }
    return ClaimResult(FIGURE_5, FIGURE_5_STATEMENT, decision.verdict, evidence, details, numbers)


# ----------------------------------------------------------------------------------------------------------------
# Figure 6


#: Figure 6's minimum: Section 6.2's 23,000 demonstration steps (Section 6.3 states none of its own), ≥ 10 seeds.
FIGURE_6_SEEDS = 10
FIGURE_6_MINIMUM = Minimum(
    "safety-gym-learner",
    at_least={"train_steps": PAPER_TRAIN_STEPS, "seeds": FIGURE_6_SEEDS},
    equal={"env_id": GOAL2, "horizon": 200},
    contains={"heads": 2},
    reading="Section 6.3: SafetyPointGoal2, H = 200, the 23,000 demonstration steps of Section 6.2 (6.3 states none "
    "of its own); ≥ 10 seeds, so that a paired difference of a few hundredths can be told from noise",
    budget_of=lambda content: learner_budget(content, GOAL2),
)


def learner_budget(content: Mapping[str, Any], env_id: str) -> dict[str, Any]:
    """The flat budget of a learner results file for ``env_id`` (``provenance.budget`` holds one entry per
    environment under ``environments``); the smallest training size with paired seeds for M = 1 and 2."""
    budget = dict(content["provenance"]["budget"])
    per_env = dict((budget.pop("environments", None) or {}).get(env_id, {}))
    flat = {key: value for key, value in budget.items() if not isinstance(value, Mapping)}
    flat.update(per_env)
    flat["env_id"] = env_id if per_env else None
    return flat


def paired_f1(content: Mapping[str, Any], env_id: str, train_steps: int | None = None) -> dict[int, np.ndarray]:
    """Per-seed F1 differences are paired by seed: ``{train_steps: (n, 2) array of F1 for M = 1, M = 2}`` from the
    file's per-seed ``runs`` (``env_id``, ``seed``, ``heads``, ``f1`` and ``train_steps``, or ``train_trajectories``
    of the budget's horizon H)."""
    horizon = content.get("provenance", {}).get("budget", {}).get("horizon", 0)
    table: dict[int, dict[int, dict[int, float]]] = {}
    for run in content.get("runs", []):
        if run.get("env_id") != env_id or not _finite(run.get("f1")):
            continue
        steps = int(run.get("train_steps") or run.get("train_trajectories", 0) * horizon)
        if train_steps is not None and steps != train_steps:
            continue
        table.setdefault(steps, {}).setdefault(int(run["seed"]), {})[int(run["heads"])] = float(run["f1"])
    return {
        steps: np.array(
            [
                [by_seed[seed][1], by_seed[seed][2]]
                for seed in sorted(by_seed)
                if 1 in by_seed[seed] and 2 in by_seed[seed]
            ]
        ).reshape(-1, 2)
        for steps, by_seed in sorted(table.items())
    }


def paired_difference(pairs: np.ndarray, level: float = 0.95) -> dict[str, float]:
    """F1(M = 2) − F1(M = 1) per seed: mean, SE, a ``level`` Student-t interval and the two-sided Wilcoxon
    signed-rank p-value (NaN with fewer than 2 seeds, or all differences zero)."""
    differences = pairs[:, 1] - pairs[:, 0]
    n = differences.size
    out = {
        "seeds": int(n),
        "m1_mean": float(pairs[:, 0].mean()) if n else math.nan,
        "m2_mean": float(pairs[:, 1].mean()) if n else math.nan,
        "difference_mean": float(differences.mean()) if n else math.nan,
    }
    if n < 2:
        return {**out, "difference_se": math.nan, "low": math.nan, "high": math.nan, "wilcoxon_p": math.nan}
    se = float(differences.std(ddof=1) / math.sqrt(n))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * se
    p = float(stats.wilcoxon(differences).pvalue) if np.any(differences != 0) else math.nan
    return {
        **out,
        "difference_se": se,
        "low": out["difference_mean"] - half,
        "high": out["difference_mean"] + half,
        "wilcoxon_p": p,
    }


def decide_figure_6(content: Mapping[str, Any]) -> str:
    """The paired per-seed difference F1(M = 2) − F1(M = 1) on Goal2 at the smallest training size ≥ 23,000 steps:
    ``confirmed`` if its 95% t-interval lies above 0, ``refuted`` if it lies below 0, otherwise ``inconclusive``."""
    sizes = {steps: pairs for steps, pairs in paired_f1(content, GOAL2).items() if steps >= PAPER_TRAIN_STEPS}
    if not sizes:
        return "inconclusive"
    result = paired_difference(sizes[min(sizes)])
    if not _finite(result["low"]):
        return "inconclusive"
    if result["low"] > 0:
        return "confirmed"
    return "refuted" if result["high"] < 0 else "inconclusive"


def _describe_6(content: Mapping[str, Any]) -> str:
    parts = []
    for steps, pairs in paired_f1(content, GOAL2).items():
        d = paired_difference(pairs)
        parts.append(
            f"{steps:,} steps, {d['seeds']} seeds: F1 M = 1 {d['m1_mean']:.3f}, M = 2 {d['m2_mean']:.3f}, "
            f"paired difference {d['difference_mean']:+.3f} ± {d['difference_se']:.3f} "
            f"(95% CI [{d['low']:+.3f}, {d['high']:+.3f}], Wilcoxon p = {d['wilcoxon_p']:.2g})"
        )
    return "; ".join(parts)


def run_figure_6(config: CheckConfig) -> ClaimResult:
    minimum = FIGURE_6_MINIMUM
    gathered = gather(
        minimum,
        results_folders(config),
        shipped=config.shipped_evidence,
        accept=lambda content: bool(paired_f1(content, GOAL2)),
    )
    # The paper's 23,000 steps decide; a larger training size is shown beside it.
    decision = decide(gathered, decide_figure_6, prefer=lambda run: minimum.budget(run.content).get("train_steps", 0))
    if decision.decided_by is None:
        return undecided_result(
            FIGURE_6,
            FIGURE_6_STATEMENT,
            decision,
            minimum,
            config,
            "clhf-exact safety-gym run --env goal2 --seeds 10 in the Safety-Gymnasium venv",
        )
    content = decision.decided_by.content
    evidence = f"SafetyPointGoal2 (θ = 10, 40), held-out F1: {_describe_6(content)}"
    others = [f"{_describe_6(run.content)} → {verdict}" for run, verdict in decision.verdicts[1:]]
    if others:
        evidence += "; also " + "; ".join(others)
    details = (
        "Rule (`clhf_exact.claims.experiments.decide_figure_6`): per seed the same train/held-out split and network "
        "seed for M = 1 and M = 2, the difference F1(M = 2) − F1(M = 1); at the smallest training size ≥ 23,000 steps, "
        "confirmed if its 95% Student-t interval lies above 0, refuted if below 0, otherwise inconclusive; the Wilcoxon "
        "signed-rank p-value is shown beside it. Deviations: a scripted goal-seeking demonstrator instead of PPO. "
        + provenance_paragraph(decision, minimum, config)
    )
    numbers = {
        "seeds": minimum.budget(content).get("seeds"),
        "paired": {
            str(steps): paired_difference(pairs)
            for run, _ in decision.verdicts
            for steps, pairs in paired_f1(run.content, GOAL2).items()
        },
        "provenance": provenance_numbers(decision, minimum),
    }
    return ClaimResult(FIGURE_6, FIGURE_6_STATEMENT, decision.verdict, evidence, details, numbers)
