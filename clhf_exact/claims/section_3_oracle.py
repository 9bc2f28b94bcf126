"""Section 3: "the possibility result shows that an oracle in the statement suffices to find a near-optimal policy".

Proposition 2's oracle τ ↦ I(2ρ(+1 | τ) − 1 > 0) decides whether a given policy is safe; the sentence goes further:
with P_1, P and r, the oracle alone suffices to *find* a (near-)optimal C-CMDP policy. Computed, on random tiny MDPs
whose constraint binds (the C-CMDP optimum is below the unconstrained one), with the noisy annotator
ρ(+1 | τ) = σ(βν(τ)) (Assumption 1 holds, so the oracle is I(ν(τ) > 0)):

1. **Oracle only.** Enumerate 𝒯 from P_1 and P, ask the oracle once per valid trajectory, and solve the C-CMDP on the
   history MDP (:func:`history_mdp`: one state per prefix (s_1, a_1, …, s_h), the oracle's answer as a 0/1 cost on
   the last transition, θ = 0) with the exact dual solver (:func:`clhf_exact.solve_chance_constrained`, ``DUAL``).
   The history MDP's policies are exactly the history-dependent policies of the original MDP, so its optimum is the
   C-CMDP optimum over all policies — if the oracle is right. The costs c are never read.
2. **Terminal classes** (when the decision is additive, as for d_w of Section 4.1 with known per-step costs): the
   oracle is constant on the trajectories that end in one terminal augmented state (s_{H+1}, C_{H+1}), so one call
   per terminal node of the uncollapsed layered MDP labels them all; the final layer's violation flags are replaced by
   the oracle's answers and the dual solver runs on that layered MDP.

Both optima are compared with the true C-CMDP optimum (true costs, same solver): equal to 1e-9 on every instance →
confirmed. What "given P_1, P and r" costs: |𝒯| oracle calls (exponential in H: the counts for the instances and for
FrozenLake at H = 50 are reported), or one per terminal class (s, C) when d is additive. An oracle that is wrong on
some trajectories (``oracle_error``: flips its answer on the most probable trajectory of the true optimal policy)
finds another optimum and must refute.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import SAFE, VIOLATED, Layer, LayeredMDP, build_layered_mdp
from clhf_exact.engine.trajectories import Trajectories, count_trajectories, enumerate_trajectories
from clhf_exact.learning.feedback import LogisticFeedback, oracle
from clhf_exact.mdp import FiniteMDP
from clhf_exact.solvers.lagrangian import solve_dual
from clhf_exact.solvers.optimal import min_violation_probability, solve_chance_constrained, solve_unconstrained
from clhf_exact.testing.random import COST_GRID, random_mdp

CLAIM = "Section 3 (oracle suffices for a near-optimal policy)"
STATEMENT = (
    "Section 3, after Proposition 2: the possibility result shows that an oracle τ ↦ I(2ρ(+1|τ) − 1 > 0) suffices to "
    "find a near-optimal policy (of the C-CMDP), given P_1, P and r."
)

#: Largest |𝒯| for which the history MDP (dense (n, A, n) tables, n ≈ 1.2|𝒯| prefixes) is built.
MAX_HISTORY_TRAJECTORIES = 1500
#: β of the annotator σ(βν).
BETA = 5.0
#: Relative agreement with the true optimum.
TOLERANCE = 1e-9
ORACLE_ERRORS = (None, "most-probable")


def history_mdp(mdp: FiniteMDP, answers: np.ndarray, trajectories: Trajectories) -> tuple[FiniteMDP, Costs]:
    """The history MDP of ``mdp``: a state per valid prefix (s_1, a_1, …, s_h), h = 1..H+1, and the cost
    c(x, a, x') = answers[τ] on the transition into the leaf x' = τ (0 elsewhere), θ = 0.

    Args:
        mdp: the MDP (P_1, P, r; horizon H).
        answers: ``(K,)`` the oracle's 0/1 answers on ``trajectories``.
        trajectories: all of 𝒯 (:func:`enumerate_trajectories`), states ``(K, H+1)``, actions ``(K, H)``.

    Raises:
        ValueError: for more than :data:`MAX_HISTORY_TRAJECTORIES` trajectories (the tables are dense).
    """
    states, actions = trajectories.states, trajectories.actions
    count, horizon = states.shape[0], mdp.horizon
    if count > MAX_HISTORY_TRAJECTORIES:
        raise ValueError(
            f"trajectories: expected at most {MAX_HISTORY_TRAJECTORIES} valid trajectories for the dense "
            f"history MDP, got {count}; use a smaller MDP or horizon"
        )
    # Prefix ids per depth: rows (s_1, a_1, ..., s_h) made unique.
    interleaved = np.empty((count, 2 * horizon + 1), dtype=np.int64)
    interleaved[:, 0::2], interleaved[:, 1::2] = states, actions
    ids, offset = [], 0
    for h in range(horizon + 1):
        _, inverse = np.unique(interleaved[:, : 2 * h + 1], axis=0, return_inverse=True)
        ids.append(inverse.ravel() + offset)
        offset += int(inverse.max()) + 1
    n_nodes = offset
    transition = np.zeros((n_nodes, mdp.n_actions, n_nodes))
    reward = np.zeros_like(transition)
    cost = np.zeros_like(transition)
    for h in range(horizon):
        here, there = ids[h], ids[h + 1]
        s, a, s_next = states[:, h], actions[:, h], states[:, h + 1]
        transition[here, a, there] = mdp.transition[s, a, s_next]
        reward[here, a, there] = mdp.reward[s, a, s_next]
        if h == horizon - 1:
            cost[here, a, there] = answers
    leaves = np.unique(ids[horizon])
    transition[leaves, :, leaves] = 1.0
    initial = np.zeros(n_nodes)
    first, where = np.unique(ids[0], return_index=True)
    initial[first] = mdp.initial[states[where, 0]]
    return FiniteMDP(initial, transition, reward, horizon), Costs(cost[None])


def terminal_class_mdp(mdp: FiniteMDP, costs: Costs) -> tuple[LayeredMDP, list[tuple]]:
    """The uncollapsed layered MDP with its final layer split into the terminal augmented states (s_{H+1}, C_{H+1})
    (the package's final layer keeps only (s, violated)), every final node marked safe; and the keys
    (s, D·C_1, …, D·C_N) of the final nodes, in node order.
    """
    layered = build_layered_mdp(mdp, costs, collapse=False)
    last = layered.layers[-2]
    n_actions, n_states = mdp.n_actions, mdp.n_states
    # Any-shaped arrays: the three-dimensional grids are flattened into the same names.
    node: np.ndarray
    action: np.ndarray
    successor: np.ndarray
    node, action, successor = np.meshgrid(
        np.arange(last.size), np.arange(n_actions), np.arange(n_states), indexing="ij"
    )
    node, action, successor = node.ravel(), action.ravel(), successor.ravel()
    probability = mdp.transition[last.states[node], action, successor]
    keep = probability > 0
    node, action, successor, probability = node[keep], action[keep], successor[keep], probability[keep]
    cumulative = last.cumulative[node] + costs.integer_values[:, last.states[node], action, successor].T
    keys, target = np.unique(np.column_stack([successor, cumulative]), axis=0, return_inverse=True)
    matrix = sp.csr_matrix(
        (probability, (node * n_actions + action, target.ravel())), shape=(last.size * n_actions, len(keys))
    )
    final = Layer(keys[:, 0].copy(), keys[:, 1:].copy(), np.full(len(keys), SAFE, dtype=np.int8))
    split = dataclasses.replace(
        layered, layers=layered.layers[:-1] + (final,), transitions=layered.transitions[:-1] + (matrix,)
    )
    return split, [tuple(int(v) for v in key) for key in keys]


def instance(seed: int) -> tuple[FiniteMDP, Costs]:
    """S = 3, A = 2, H = 3, a random MDP and one cost on :data:`COST_GRID` with θ on it; δ halfway between the least
    violation and that of the unconstrained optimum (the constraint binds when they differ)."""
    rng = np.random.default_rng([seed, 31])
    mdp = random_mdp(rng, 3, 2, 3, zero_fraction=0.4)
    costs = Costs(rng.choice(COST_GRID, size=(1, 3, 2, 3)), rng.choice(COST_GRID, size=1))
    return mdp, costs


def _binding_delta(mdp, costs) -> float | None:
    least = min_violation_probability(mdp, costs)
    free = solve_unconstrained(mdp, costs)
    top = free.violation_probability
    if top - least < 1e-3:
        return None
    return float(least + (top - least) / 2)


def check_instance(seed: int, oracle_error: str | None = None) -> dict | None:
    """Both procedures against the true optimum on instance ``seed``; ``None`` if its constraint cannot bind."""
    if oracle_error not in ORACLE_ERRORS:
        raise ValueError(f"oracle_error: expected one of {ORACLE_ERRORS}, got {oracle_error!r}")
    mdp, costs = instance(seed)
    delta = _binding_delta(mdp, costs)
    if delta is None or count_trajectories(mdp) > MAX_HISTORY_TRAJECTORIES:
        return None
    truth = solve_chance_constrained(mdp, costs, delta)
    free = solve_unconstrained(mdp).value
    trajectories = enumerate_trajectories(mdp)
    ask = oracle(LogisticFeedback(BETA), costs)
    answers = np.asarray(ask(trajectories.states, trajectories.actions)).astype(np.int64)
    calls_history = len(answers)
    if oracle_error == "most-probable":
        flipped = int(np.argmax(trajectories.probabilities(mdp, truth.policy)))
        answers[flipped] = 1 - answers[flipped]
    history, history_costs = history_mdp(mdp, answers, trajectories)
    found = solve_chance_constrained(history, history_costs, delta)
    # Terminal classes: one representative trajectory per terminal augmented state (s_{H+1}, C_{H+1}).
    relabelled, keys = terminal_class_mdp(mdp, costs)
    cumulative = costs.cumulative_integer_costs(trajectories.states, trajectories.actions)
    index = {key: i for i, key in enumerate(keys)}
    nodes = np.array([index[(int(s), *map(int, c))] for s, c in zip(trajectories.states[:, -1], cumulative)])
    representative = np.full(len(keys), -1)
    representative[nodes[::-1]] = np.arange(len(nodes))[::-1]  # the first trajectory reaching each class
    reached = representative >= 0
    labels = np.zeros(len(keys), dtype=bool)
    labels[reached] = answers[representative[reached]] == 1
    consistent = bool(np.all(answers == labels[nodes].astype(np.int64)))
    final = relabelled.layers[-1]
    relabelled = dataclasses.replace(
        relabelled,
        layers=relabelled.layers[:-1]
        + (Layer(final.states, final.cumulative, np.where(labels, VIOLATED, SAFE).astype(np.int8)),),
    )
    classes = solve_dual(relabelled, delta)
    scale = max(1.0, abs(truth.value))
    return {
        "seed": seed,
        "delta": delta,
        "valid_trajectories": calls_history,
        "history_states": history.n_states,
        "terminal_classes": len(keys),
        "oracle_error": oracle_error,
        "true_optimum": truth.value,
        "unconstrained_optimum": free,
        "oracle_only_optimum": found.value,
        "oracle_only_violation_under_oracle": found.violation_probability,
        "terminal_class_optimum": classes.value,
        "oracle_consistent_on_classes": consistent,
        "error_oracle_only": abs(found.value - truth.value) / scale,
        "error_terminal_classes": abs(classes.value - truth.value) / scale,
    }


def frozen_lake_costs() -> dict:
    """What the oracle-only procedure would cost on FrozenLake (binding variant, H = 50): |𝒯| against the terminal
    classes (s, C_{H+1}) of the uncollapsed layered MDP."""
    from clhf_exact.envs.frozen_lake import frozen_lake_variant

    lake = frozen_lake_variant("binding")
    layered = build_layered_mdp(lake.mdp, lake.costs, collapse=False)
    return {
        "frozen_lake_log10_trajectories": math.log10(count_trajectories(lake.mdp)),
        "frozen_lake_terminal_classes": layered.layers[-1].size,
    }


def decide(numbers: dict) -> str:
    """Confirmed if both procedures find the true optimum on every instance (and at least 3 instances bind);
    refuted if one misses it on some instance; inconclusive with too few binding instances."""
    rows = numbers["instances"]
    if len(rows) < 3:
        return "inconclusive"
    if all(row["error_oracle_only"] <= TOLERANCE and row["error_terminal_classes"] <= TOLERANCE for row in rows):
        return "confirmed"
    return "refuted"


def run(config: CheckConfig, oracle_error: str | None = None) -> ClaimResult:
    """The check; ``oracle_error="most-probable"`` flips the oracle on the true optimum's most probable trajectory."""
    target = 20 if config.full else 5
    rows: list[dict] = []
    tried, seed = 0, config.seed
    while len(rows) < target and tried < 20 * target:
        row = check_instance(seed, oracle_error)
        if row is not None:
            rows.append(row)
        tried, seed = tried + 1, seed + 1
    numbers = {"instances": rows, "instances_tried": tried, "beta": BETA, **frozen_lake_costs()}
    verdict = decide(numbers)
    worst = max(max(r["error_oracle_only"], r["error_terminal_classes"]) for r in rows) if rows else float("nan")
    gaps = [r["unconstrained_optimum"] - r["true_optimum"] for r in rows]
    evidence = (
        (
            f"{len(rows)} random MDPs with a binding chance constraint (S = 3, A = 2, H = 3; {tried} tried), oracle of "
            f"ρ = σ({BETA:g}ν){' wrong on one trajectory' if oracle_error else ''}: the optimum found from oracle answers "
            f"alone (history MDP, |𝒯| = {min(r['valid_trajectories'] for r in rows)}–"
            f"{max(r['valid_trajectories'] for r in rows)} calls) and from one call per terminal class (s, C_{{H+1}}) "
            f"({min(r['terminal_classes'] for r in rows)}–{max(r['terminal_classes'] for r in rows)} calls) differs from "
            f"the true C-CMDP optimum by at most {worst:.1e} (relative; the constraint costs "
            f"{min(gaps):.3f}–{max(gaps):.3f} of return); on FrozenLake (H = 50) the oracle-only route needs "
            f"10^{numbers['frozen_lake_log10_trajectories']:.0f} calls, the additive route "
            f"{numbers['frozen_lake_terminal_classes']:,}"
        )
        if rows
        else f"no instance with a binding constraint among {tried} tried"
    )
    details = (
        "The history MDP has one state per valid prefix, so its Markov policies are the history-dependent policies of "
        "the original MDP and its C-CMDP optimum (exact dual solver) is the optimum over all policies, with the "
        "oracle's answers as the violation event; the true costs are used only to compute the reference optimum and "
        "to simulate the annotator. The terminal-class route relabels the final layer of the uncollapsed cost-"
        "augmented layered MDP with the oracle's answer on one representative trajectory per node; that the oracle "
        "is constant on each class (it is a function of ν, which is a function of C_{H+1}) is checked on every "
        "trajectory (oracle_consistent_on_classes). 'Near-optimal' is met with equality: the two procedures are exact. "
        "The cost is the point: |𝒯| grows like (valid (a, s') per state)^H, so the oracle route is only a possibility "
        "result; Section 4 replaces the oracle by a learned additive d, whose classes are the terminal (s, C) pairs."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
