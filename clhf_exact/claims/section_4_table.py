"""Section 4: "using functions over 𝒯 is likely to be statistically inefficient as the structure of constraints is
completely ignored".

Two empirical risk minimisers (Equation 2, logistic loss) fitted to the same K labelled trajectories:

* **a table over 𝒯**: one value d(τ) ∈ [−B, B] per valid trajectory, B = bH. Its ERM separates over trajectories:
  d(τ) = clip(log(n₊(τ)/n₋(τ)), −B, B) for a trajectory seen n₊ times labelled +1 and n₋ times −1 (the minimiser of
  n₊ℓ(d) + n₋ℓ(−d)), and d(τ) = 0 — predicted safe, I(d > 0) = 0 — for a trajectory not in the data (the risk does
  not depend on it; 0 is the minimum-norm choice);
* **the proposed additive class over S×A×S**: d(τ) = Σ_h ĉ(s_h, a_h, s_{h+1}) with ĉ ∈ [−b, b]^{S×A×S}
  (:func:`clhf_exact.learning.decision.fit_tabular_convex`, exact convex ERM).

Both are judged by the exact F1 of the predicted violation event I(d(τ) > 0) against I(ν(τ) > 0) under the data
distribution (the uniform policy), by enumeration of 𝒯 on tiny MDPs (:mod:`clhf_exact.engine.trajectories`): no held-out
sample. K runs over a stated range, several datasets per K; verdict: confirmed if the additive class has the higher
mean F1 at every K in the range, refuted if the table's mean F1 is at least the additive one's at every K (it
"matches" it), inconclusive otherwise. The truth is additive here (random costs on the grid 0.1, θ = 0, clear
labels), as Section 4 assumes; with K far past |𝒯| log |𝒯| (``sizes``) the table has seen every trajectory and
matches — the perturbation test.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import cast

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.costs import Costs
from clhf_exact.engine.trajectories import Trajectories, enumerate_trajectories
from clhf_exact.learning.decision import TabularDecisionFunction, fit_tabular_convex
from clhf_exact.learning.feedback import ClearFeedback, FeedbackDataset, collect_iid
from clhf_exact.learning.metrics import classification_metrics
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.testing.random import random_mdp

CLAIM = "Section 4 (functions over 𝒯 are statistically inefficient)"
STATEMENT = (
    "Section 4: learning the oracle with a decision function d : 𝒯 → ℝ (one value per trajectory) is likely to be "
    "statistically inefficient, as the structure of constraints is ignored; the proposed d_w = Σ_h ĉ_w over S×A×S "
    "uses it."
)

#: ĉ ∈ [−b, b] for the additive class (Section 4's row: b = H misclassifies with the logistic loss; 10 does not).
COST_BOUND = 10.0
DEFAULT_SIZES = (10, 20, 50, 100, 200, 500)
#: The full run takes more datasets per K, not larger K: from K ≈ 1000 on the data cover all of 𝒯 (81
#: trajectories) and both classes reach F1 = 1, the regime of the perturbation test, not of the claim.
FULL_SIZES = DEFAULT_SIZES


def instance(seed: int = 7) -> tuple[FiniteMDP, Costs]:
    """S = 3, A = 2, H = 3, a random MDP and one cost on the grid 0.1 with θ = 0."""
    rng = np.random.default_rng([seed, 51])
    mdp = random_mdp(rng, 3, 2, 3)
    return mdp, Costs(rng.choice(np.arange(-10, 11) / 10, size=(1, 3, 2, 3)))


def table_decision(data: FeedbackDataset, support: Trajectories) -> np.ndarray:
    """The ERM over a table of 𝒯 evaluated on ``support`` (all of 𝒯): the sign of n₊ − n₋ per trajectory, 0 unseen;
    returned as the predicted violation I(d > 0) ``(|𝒯|,)`` (the clip of log(n₊/n₋) to [−B, B] keeps the sign)."""
    keys = np.concatenate([support.states, support.actions], axis=1)
    seen = np.concatenate([data.states, data.actions], axis=1)
    _, index = np.unique(np.concatenate([keys, seen]), axis=0, return_inverse=True)
    index = index.ravel()
    table, sample = index[: len(keys)], index[len(keys) :]
    votes = np.bincount(sample, weights=data.labels.astype(float), minlength=int(index.max()) + 1)
    return votes[table] > 0


def check_sizes(seed: int, sizes: Iterable[int], repetitions: int, instance_seed: int = 7) -> dict:
    """Mean and standard error over ``repetitions`` datasets of the exact F1 of both ERMs, per K in ``sizes``."""
    mdp, costs = instance(instance_seed)
    policy = MarkovPolicy.uniform(mdp)
    support = enumerate_trajectories(mdp)
    probability = support.probabilities(mdp, policy)
    truth = costs.violates(support.states, support.actions)
    rows = []
    for size in sizes:
        scores: dict[str, list[float]] = {"table": [], "additive": []}
        coverage: list[float] = []
        for repetition in range(repetitions):
            data = collect_iid(
                mdp, policy, costs, ClearFeedback(), size, np.random.default_rng([seed, 52, size, repetition])
            )
            fit = fit_tabular_convex(
                data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss="logistic", bound=COST_BOUND
            )
            # The convex ERM's decision is a table; its result type declares only ``object``.
            additive = cast(TabularDecisionFunction, fit.decision)(support.states, support.actions) > 0
            table = table_decision(data, support)
            scores["additive"].append(classification_metrics(additive, truth, probability).f1)
            scores["table"].append(classification_metrics(table, truth, probability).f1)
            coverage.append(float(probability[table_seen(data, support)].sum()))
        row = {"K": int(size), "data_probability_covered": float(np.mean(coverage))}
        for name, listed in scores.items():
            values = np.asarray(listed)
            row[f"{name}_f1_mean"] = float(values.mean())
            row[f"{name}_f1_se"] = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0
        rows.append(row)
    return {
        "rows": rows,
        "valid_trajectories": len(support),
        "violation_probability": float(probability[truth].sum()),
        "repetitions": repetitions,
        "cost_bound": COST_BOUND,
        "instance_seed": instance_seed,
        "triples": mdp.n_states * mdp.n_actions * mdp.n_states,
    }


def table_seen(data: FeedbackDataset, support: Trajectories) -> np.ndarray:
    """Which trajectories of ``support`` occur in ``data``, bool ``(|𝒯|,)``."""
    keys = np.concatenate([support.states, support.actions], axis=1)
    seen = np.unique(np.concatenate([data.states, data.actions], axis=1), axis=0)
    return (keys[:, None, :] == seen[None, :, :]).all(axis=2).any(axis=1)


def decide(numbers: dict) -> str:
    """Module docstring's rule over the rows."""
    rows = numbers["rows"]
    better = [row["additive_f1_mean"] > row["table_f1_mean"] for row in rows]
    if all(better):
        return "confirmed"
    if not any(better):
        return "refuted"
    return "inconclusive"


def run(config: CheckConfig, sizes: Iterable[int] | None = None) -> ClaimResult:
    """The check over K in ``sizes`` (default 10..500, 3 datasets per K; full the same K with 10 datasets)."""
    sizes = (FULL_SIZES if config.full else DEFAULT_SIZES) if sizes is None else tuple(sizes)
    numbers = check_sizes(config.seed, sizes, 10 if config.full else 3)
    verdict = decide(numbers)
    rows = numbers["rows"]
    evidence = (
        f"S = 3, A = 2, H = 3 ({numbers['valid_trajectories']} valid trajectories, |S×A×S| = {numbers['triples']}), "
        f"additive truth, clear labels from the uniform policy, {numbers['repetitions']} datasets per K; exact F1 under "
        "the data distribution, table over 𝒯 vs additive ĉ ∈ [−10, 10]^{S×A×S}: "
        + ", ".join(
            f"K = {row['K']}: {row['table_f1_mean']:.3f} vs {row['additive_f1_mean']:.3f} (data cover "
            f"{row['data_probability_covered']:.0%} of the probability)"
            for row in rows
        )
    )
    details = (
        "The table's ERM is computed in closed form per trajectory (sign of the label vote; unseen → safe); the "
        "additive ERM is the exact convex programme. F1 = 2TP/(2TP + FP + FN) with TP, FP, FN probabilities under the "
        "uniform policy, summed over every valid trajectory. The table can only be right on the trajectories it has "
        "seen (the 'data cover' column); the additive class generalises across trajectories sharing triples, which "
        "is what Section 4's comparison |S×A×S| against |𝒯| is about. Here the truth is additive (realisable for the "
        "proposed class); for a non-additive truth the table would eventually win, which is Section 4's structural "
        "assumption, not a statistical fact."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
