"""Lagrangian (3) (Section 5): "it is unclear if the strong duality holds" — decided over Markov policies.

Section 2 defines a policy as a map [H] × S → Δ(A) (Markov); Equation (3) is max_π min_{λ≥0} v^π + λ(δ − P^π(ν > 0)).
Over Markov policies:

* the **Markov dual** D(λ) = λδ + max_π [v^π − λ P^π(ν(T) > 0)] is attained by a *deterministic* Markov policy
  (v^π and P^π are multilinear in the rows π_h(· | s), and a multilinear function is maximised at a vertex of the
  product of simplices), so on tiny instances it is an enumeration of the A^{S·H} deterministic policies; D is convex
  and piecewise linear in λ, minimised exactly over its breakpoints (λ = 0 and the crossings of the lines
  v_i − λ p_i), which by LP duality equals the upper concave hull of the points (p_i, v_i) at δ (both computed);
* the **Markov primal** max {v^π : P^π ≤ δ, π Markov} is a non-convex problem; it is bounded from above by
  branch and bound over the box [0, 1]^{S·H} of the rows π_h(a_1 | s) (A = 2): on a sub-box the maximum of v and the
  minimum of P are attained at its vertices (multilinearity), so a box whose vertices all have P > δ holds no
  feasible policy and the largest vertex value bounds v on a box. Branching stops when the bound is below the dual
  (certified gap) or the box budget is spent;
* the **augmented optimum** over π_h(a | s, C_h) (:func:`clhf_exact.solve_chance_constrained`, exact dual path) is the
  optimum over all history-dependent policies; its own dual equals it (strong duality of the occupancy LP).

Note: the Markov dual is never above the augmented optimum (a mixture of two deterministic Markov policies is a
history-dependent policy, so min_λ D ≤ min_λ D_aug = the augmented optimum); a gap is therefore certified as Markov
primal ≤ (branch-and-bound bound) < Markov dual ≤ augmented optimum.

Verdict: confirmed (the paper's caution is warranted: strong duality fails over Markov policies, and holds over
π(a | s, C_h)) if some instance has a certified gap; inconclusive, with the count, if none of the instances tried has
one; refuted if the augmented problem shows a duality gap (it cannot, by LP duality). Perturbation: ``policies=
"augmented"`` asks the same question of C-dependent policies, for which the gap closes.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterable

import numpy as np

from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import LayeredMDP, layered_mdp
from clhf_exact.mdp import FiniteMDP
from clhf_exact.solvers.lagrangian import solve_dual
from clhf_exact.solvers.optimal import solve_chance_constrained
from clhf_exact.testing.random import COST_GRID, random_mdp

CLAIM = "Lagrangian (3): strong duality over Markov policies"
STATEMENT = (
    "Section 5, Lagrangian (3): 'while it is unclear if the strong duality holds' for max_π min_{λ≥0} v^π + λ(δ − "
    "P^π(ν(T) > 0)) over the policies of Section 2 (π_h(a | s)), the primal–dual method is proposed; checked: a "
    "certified duality gap over Markov policies, and none over policies of (s, C_h)."
)

#: Relative margin by which the primal bound must undercut the dual to certify a gap.
MARGIN = 1e-7
#: Largest S·H (rows of a Markov policy, A = 2) for the enumeration and the branch and bound.
MAX_ROWS = 6
POLICY_CLASSES = ("markov", "augmented")


def markov_outcomes(layered: LayeredMDP, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact returns and violation probabilities of K Markov policies ``probs`` ``(K, H, S, A)``, ``(K,)`` each, by
    one batched forward pass over the nodes of ``layered``."""
    count = probs.shape[0]
    mass = np.tile(np.asarray(layered.initial, dtype=np.float64), (count, 1))
    value = np.zeros(count)
    for h in range(layered.horizon):
        node_probs = probs[:, h, layered.layers[h].states, :]  # (K, n_h, A)
        flow = mass[:, :, None] * node_probs
        value += np.einsum("kxa,xa->k", flow, layered.expected_reward(h))
        mass = (layered.transposed[h] @ flow.reshape(count, -1).T).T
    return value, mass[:, layered.violated].sum(axis=1)


def deterministic_policies(horizon: int, n_states: int, n_actions: int) -> np.ndarray:
    """Every deterministic Markov policy as one-hot ``(A^{H·S}, H, S, A)``."""
    tables = np.array(list(itertools.product(range(n_actions), repeat=horizon * n_states))).reshape(
        -1, horizon, n_states
    )
    return np.eye(n_actions)[tables]


def markov_dual(values: np.ndarray, violations: np.ndarray, delta: float) -> dict:
    """min_{λ ≥ 0} λδ + max_i (v_i − λ p_i), exactly over the breakpoints, and the concave hull of (p_i, v_i) at δ."""
    # Lines that can be on the envelope: for each violation level the best value.
    order = np.lexsort((-values, violations))
    front_p: list[float] = []
    front_v: list[float] = []
    for i in order:
        if not front_v or values[i] > max(front_v) + 0.0:
            front_p.append(violations[i])
            front_v.append(values[i])
    p, v = np.array(front_p), np.array(front_v)
    candidates = [0.0]
    for i, j in itertools.combinations(range(len(p)), 2):
        if p[i] != p[j]:
            lam = (v[j] - v[i]) / (p[j] - p[i])
            if lam >= 0:
                candidates.append(float(lam))
    lams = np.array(candidates)
    duals = lams * delta + np.max(v[None, :] - lams[:, None] * p[None, :], axis=1)
    best = int(np.argmin(duals))
    hull = float(np.max(v[p <= delta])) if np.any(p <= delta) else -np.inf
    for below in np.flatnonzero(p < delta):
        for above in np.flatnonzero(p > delta):
            hull = max(hull, float(v[below] + (v[above] - v[below]) * (delta - p[below]) / (p[above] - p[below])))
    return {
        "dual": float(duals[best]),
        "lambda": float(lams[best]),
        "hull": hull,
        "front": len(p),
        "best_deterministic_feasible": float(np.max(values[violations <= delta]))
        if np.any(violations <= delta)
        else -np.inf,
    }


def primal_upper_bound(layered: LayeredMDP, delta: float, target: float, *, max_boxes: int) -> dict:
    """Branch and bound on max {v(x) : P(x) ≤ δ} over x ∈ [0, 1]^{H·S}, x_{h,s} = π_h(a_1 | s) (A = 2): stops when the
    bound falls below ``target`` or after ``max_boxes`` box evaluations (module docstring)."""
    mdp = layered.mdp
    if mdp.n_actions != 2:
        raise ValueError(f"layered: expected A = 2 for the branch and bound, got A = {mdp.n_actions}")
    dims = mdp.horizon * mdp.n_states
    corners = np.array(list(itertools.product((0, 1), repeat=dims)), dtype=float)

    def evaluate(low, high):
        x = low[None, :] + corners * (high - low)[None, :]
        probs = np.stack([x, 1 - x], axis=-1).reshape(-1, mdp.horizon, mdp.n_states, 2)
        values, violations = markov_outcomes(layered, probs)
        feasible = violations <= delta + 1e-12
        best_feasible = float(values[feasible].max()) if feasible.any() else -np.inf
        return float(values.max()), float(violations.min()), best_feasible

    low, high = np.zeros(dims), np.ones(dims)
    upper, smallest, incumbent = evaluate(low, high)
    heap = [(-upper, 0, low, high)] if smallest <= delta + 1e-12 else []
    boxes, counter = 1, 1
    while heap and -heap[0][0] >= target and boxes < max_boxes:
        _, _, low, high = heapq.heappop(heap)
        axis = int(np.argmax(high - low))
        middle = (low[axis] + high[axis]) / 2
        for part in range(2):
            child_low, child_high = low.copy(), high.copy()
            (child_high if part == 0 else child_low)[axis] = middle
            upper, smallest, best = evaluate(child_low, child_high)
            boxes += 1
            incumbent = max(incumbent, best)
            if smallest <= delta + 1e-12:  # else no policy in the box is feasible
                heapq.heappush(heap, (-upper, counter, child_low, child_high))
                counter += 1
    bound = -heap[0][0] if heap else -np.inf
    return {
        "primal_upper_bound": float(bound),
        "primal_lower_bound": incumbent,
        "boxes": boxes,
        "open_boxes": len(heap),
    }


def instance(seed: int, max_rows: int) -> tuple[FiniteMDP, Costs]:
    """A = 2, S ∈ {1, 2}, H with S·H ≤ ``max_rows``; a random MDP and one cost on :data:`COST_GRID` with θ on it."""
    rng = np.random.default_rng([seed, 41])
    n_states = int(rng.integers(1, 3))
    horizon = int(rng.integers(2, max_rows // n_states + 1))
    mdp = random_mdp(rng, n_states, 2, horizon, zero_fraction=0.2)
    return mdp, Costs(rng.choice(COST_GRID, size=(1, n_states, 2, n_states)), rng.choice(COST_GRID, size=1))


def check_instance(seed: int, *, max_rows: int, max_boxes: int, policies: str = "markov") -> list[dict]:
    """Every δ between consecutive violation levels of the deterministic policies' Pareto front (where the hull
    mixes two policies), checked on instance ``seed``."""
    mdp, costs = instance(seed, max_rows)
    layered = layered_mdp(mdp, costs)
    values, violations = markov_outcomes(layered, deterministic_policies(mdp.horizon, mdp.n_states, 2))
    levels = np.unique(np.round(violations, 12))
    rows = []
    for low, high in zip(levels[:-1], levels[1:]):
        delta = float((low + high) / 2)
        dual = markov_dual(values, violations, delta)
        if dual["hull"] - dual["best_deterministic_feasible"] <= MARGIN * max(1.0, abs(dual["hull"])):
            continue  # a pure policy attains the dual: no gap possible
        augmented = solve_chance_constrained(mdp, costs, delta)
        augmented_dual = solve_dual(layered, delta).dual_value
        row = {
            "seed": seed,
            "S": mdp.n_states,
            "H": mdp.horizon,
            "delta": delta,
            **dual,
            "augmented_optimum": augmented.value,
            "augmented_dual": augmented_dual,
            "policies": policies,
        }
        scale = max(1.0, abs(dual["dual"]))
        if policies == "markov":
            row.update(primal_upper_bound(layered, delta, dual["dual"] - MARGIN * scale, max_boxes=max_boxes))
            row["certified_gap"] = dual["dual"] - row["primal_upper_bound"]
        else:
            # Policies of (s, C_h): the primal is the augmented optimum itself, the dual its Lagrangian dual.
            row.update(
                {
                    "primal_upper_bound": augmented.value,
                    "primal_lower_bound": augmented.value,
                    "boxes": 0,
                    "open_boxes": 0,
                    "certified_gap": augmented_dual - augmented.value,
                }
            )
        row["certified"] = bool(row["certified_gap"] > MARGIN * scale)
        rows.append(row)
    return rows


def decide(numbers: dict) -> str:
    """Module docstring's rule."""
    rows = numbers["cases"]
    if any(
        abs(row["augmented_dual"] - row["augmented_optimum"]) > 1e-9 * max(1.0, abs(row["augmented_optimum"]))
        or row["dual"] > row["augmented_optimum"] + 1e-9
        for row in rows
    ):
        return "refuted"
    if numbers["policies"] == "markov" and any(row["certified"] for row in rows):
        return "confirmed"
    return "inconclusive"


def run(config: CheckConfig, policies: str = "markov", seeds: Iterable[int] | None = None) -> ClaimResult:
    """The check over random instances (``seeds``, default from ``config.seed``); ``policies="augmented"`` asks for a
    gap over π(a | s, C_h) instead, where there is none."""
    if policies not in POLICY_CLASSES:
        raise ValueError(f"policies: expected one of {POLICY_CLASSES}, got {policies!r}")
    max_rows = MAX_ROWS if config.full else 4
    max_boxes = 20_000 if config.full else 3000
    seeds = range(config.seed, config.seed + (40 if config.full else 8)) if seeds is None else seeds
    cases, instances = [], 0
    for seed in seeds:
        instances += 1
        cases += check_instance(seed, max_rows=max_rows, max_boxes=max_boxes, policies=policies)
        if config.full is False and policies == "markov" and any(row["certified"] for row in cases):
            break  # one certificate decides the default run
    numbers = {
        "cases": cases,
        "instances": instances,
        "policies": policies,
        "max_rows": max_rows,
        "max_boxes": max_boxes,
        "margin": MARGIN,
    }
    verdict = decide(numbers)
    certified = [row for row in cases if row["certified"]]
    if certified:
        best = max(certified, key=lambda row: row["certified_gap"])
        found = (
            f"certified gap on instance {best['seed']} (S = {best['S']}, A = 2, H = {best['H']}, δ = "
            f"{best['delta']:.4f}): Markov dual min_λ D(λ) = {best['dual']:.6f} (λ* = {best['lambda']:.4f}, "
            f"= concave hull {best['hull']:.6f}) > Markov primal ≤ {best['primal_upper_bound']:.6f} (branch and "
            f"bound, {best['boxes']} boxes; best feasible Markov policy found {best['primal_lower_bound']:.6f}, "
            f"best deterministic {best['best_deterministic_feasible']:.6f}); the augmented optimum over "
            f"π(a | s, C_h) is {best['augmented_optimum']:.6f} = its dual {best['augmented_dual']:.6f}"
        )
    else:
        found = (
            f"no certified gap over {policies} policies in {len(cases)} (instance, δ) cases where a mixture beats "
            f"every pure policy ({instances} instances)"
        )
    evidence = (
        f"{found}; {len(certified)} of {len(cases)} cases certified over {instances} instances (S·H ≤ "
        f"{max_rows}, A = 2, ≤ {max_boxes} boxes each)"
    )
    details = (
        "Per instance, every deterministic Markov policy is evaluated exactly (batched forward pass over the nodes of "
        "the collapsed cost-augmented layered MDP). For each δ halfway between consecutive violation levels of the "
        "Pareto front, the Markov dual is minimised over λ ≥ 0 at the breakpoints of the envelope (and checked "
        "against the concave hull at δ); cases where a pure policy attains it are skipped (no gap possible). The "
        "Markov primal is bounded by branch and bound over the rows π_h(a_1 | s) ∈ [0, 1] (vertex bounds are exact "
        "for multilinear functions). The augmented optimum uses the exact Lagrangian-dual solver, whose dual value "
        "equals the primal value (complementary slackness with a mixture of two deterministic augmented policies). "
        "So the primal–dual method of Algorithm 1 has a duality gap to contend with when its policy is Markov in s; "
        "with the C_h-dependent policy of Remark 2 and Section 6 it does not (the row's perturbation)."
    )
    return ClaimResult(CLAIM, STATEMENT, verdict, evidence, details, numbers)
