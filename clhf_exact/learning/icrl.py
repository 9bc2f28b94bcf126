"""The ICRL baseline of Section 6.1: Malik et al. (2021), "Inverse Constrained Reinforcement Learning", ICML.

Malik et al. infer a Markovian constraint from expert demonstrations by maximum likelihood in the maximum-entropy
model p_θ(τ) ∝ exp(β r(τ)) ζ_θ(τ), ζ_θ(τ) = Π_h ζ_θ(s_h, a_h) with a feasibility ζ_θ ∈ (0, 1) (cost 1 − ζ). They
alternate (i) a *forward* step, constrained RL of the nominal policy under the current cost, and (ii) a *backward*
step, several epochs of gradient ascent on the expert log-likelihood, whose gradient is

    E_{τ ~ D}[∇ Σ_h log ζ_θ(s_h, a_h)] − E_{τ ~ π_θ̄}[ω̂(τ) ∇ Σ_h log ζ_θ(s_h, a_h)],

the second expectation over rollouts of the forward step's policy π_θ̄, reweighted to the current θ by the
self-normalised importance weights ω̂(τ) ∝ ω(τ) = Π_h ζ_θ(s_h, a_h) / ζ_θ̄(s_h, a_h) (the paper's Section 6.3
ω(τ) = Π_h ω(s_h, a_h)); a backward step stops early once the sample KL divergences between the rollout and the
reweighted distributions pass a target (their code: ``icrl/constraint_net.py``).

The paper's modifications (Section 6.1), both implemented here:

* the constraint depends on the next state too: ζ(s, a, s'), so the learned per-step cost is
  ĉ(s, a, s') = 1 − ζ(s, a, s') ∈ (0, 1), a table ``(S, A, S)``;
* the forward step satisfies a *chance* constraint, P^π(Σ_h ĉ(S_h, A_h, S_{h+1}) > θ) ≤ δ, optimised by CCPG
  (Algorithm 1), instead of Malik et al.'s expected-cost PPO-Lagrangian.

This implementation, for finite MDPs (shapes with the letters of docs/design.md: S, A, H, K):

* ζ is *tabular*, ζ = sigmoid(z) with one logit per triple (s, a, s') (Malik et al. use a sigmoid MLP on (s, a)); the
  backward objective and its gradient are closed-form functions of triple counts (numpy: no torch needed), ascended
  by Adam (Malik et al.'s optimiser) on the full batch (their default ``cn_batch_size=None``), with their regulariser
  −regularizer · (mean_expert (1 − ζ) + mean_nominal (1 − ζ)) — on by default here (0.5; theirs is 0), because
  without it a table drifts to ζ ≈ 0 everywhere (see :func:`fit_icrl`);
* the threshold θ (``threshold``): ĉ ≈ 1 marks an infeasible step and ĉ ≈ 0 a feasible one, so Σ_h ĉ counts
  infeasible steps; Malik et al.'s constraint is hard (ζ(τ) = 0 as soon as one step is infeasible), which any
  θ ∈ [0, 1) expresses for a 0/1 feasibility; the default θ = 1/2 is the midpoint. Larger θ tolerates that many
  infeasible steps;
* the forward step is CCPG on the learned cost *rounded to the grid k/D* (``denominator`` D): the exact engine
  decides Σ_h ĉ > θ in integer arithmetic, and the cost-augmented layered MDP has ~(θD + 1)·S nodes per layer
  (ĉ ≥ 0, so a trajectory past θ is decided), which is what keeps it fast. ``optimizer="exact"`` uses the exact
  twin :func:`clhf_exact.learning.ccpg.ccpg_exact` (a deviation: exact gradients and violation probabilities instead of
  sampled ones; fast and noise-free), ``optimizer="sampled"`` the sampled torch :func:`clhf_exact.learning.ccpg.ccpg`.
  Each forward step starts CCPG afresh (its policy lives on the layered MDP of the current costs, which changes
  with them); Malik et al. continue training one agent;
* if no policy meets P(Σ ĉ > θ) ≤ δ under the current ĉ, the forward step uses the tightest feasible level
  δ_k = min_π P^π(Σ ĉ > θ) instead (Malik et al.'s Lagrangian never fails, it just raises λ); when every trajectory
  violates (δ_k = 1, e.g. at the start, where ĉ = 1/2 everywhere), P ≡ 1 has zero gradient and CCPG's policy steps
  are those of the return alone, so CCPG is run on a constraint that never binds, and its largest-return iterate
  is taken (the least-violating rule would tie everywhere);
* nominal rollouts are sampled from the forward step's cost-augmented policy π(a | s, C_h) itself
  (:func:`clhf_exact.learning.feedback.sample_trajectories`), n = K by default (Malik et al. sample as many rollouts as expert ones);
* the KL early stopping uses the self-normalised sample estimates KL(π_θ̄ ‖ π_θ) ≈ −mean_j log ω̃_j and
  KL(π_θ ‖ π_θ̄) ≈ mean_j ω̃_j log ω̃_j, ω̃ = ω / mean ω (both ≥ 0; Malik et al.'s code uses the unnormalised ω),
  with their default targets 10.

The learned decision function is d(τ) = Σ_h ĉ(s_h, a_h, s_{h+1}) − θ with the rounded ĉ — exactly the constraint
the final policy was optimised against — as a :class:`~clhf_exact.learning.decision.TabularDecisionFunction` ``(1, S, A, S)``
(heads ĉ − θ/H), for :func:`clhf_exact.learning.metrics.exact_metrics`.

Reporting is exact and cheap: the true violation probability of a cost-augmented CCPG policy
(:func:`clhf_exact.engine.evaluation.violation_probability`) and the exact F1/recall of the learned constraint
(:func:`clhf_exact.learning.metrics.learned_constraint_metrics`) both run one forward pass over pairs of nodes of two
collapsed layered MDPs (:func:`clhf_exact.engine.evaluation.joint_outcomes`), ~0.2 s on FrozenLake (H = 50).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import (
    ROUND_OFF,
    check_choice,
    check_delta,
    check_mdp,
    check_number,
    check_positive_int,
    check_seed,
)
from clhf_exact.costs import Costs, CostsLike, as_costs
from clhf_exact.engine.aliases import PolicyLike
from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import violation_probability
from clhf_exact.learning.ccpg import ccpg, ccpg_exact
from clhf_exact.learning.decision import TabularDecisionFunction, triple_counts
from clhf_exact.learning.feedback import sample_trajectories
from clhf_exact.learning.metrics import learned_constraint_metrics
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, as_policy
from clhf_exact.results import History, LearningCurve, PolicyResult
from clhf_exact.solvers.optimal import min_violation_probability

if TYPE_CHECKING:
    from clhf_exact.learning.ccpg import _CarriesMDP

OPTIMIZERS = ("exact", "sampled")
#: CCPG settings used unless ``ccpg_options`` overrides them (keyword arguments of ccpg_exact / ccpg).
CCPG_DEFAULTS: dict[str, dict[str, Any]] = {
    "exact": {"iterations": 200, "learning_rate": 0.5, "dual_learning_rate": 20.0},
    "sampled": {"iterations": 100, "batch_episodes": 64},
}
#: Adam's moment decays and the ε of Malik et al.'s constraint optimiser.
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-5


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class ICRLResult(PolicyResult):
    """The outcome of :func:`fit_icrl` (a :class:`~clhf_exact.results.PolicyResult`).

    Attributes:
        status: ``"feasible"`` if the final policy meets P^π(Σ_h ĉ > θ) ≤ δ exactly under the learned costs,
            else ``"infeasible"``.
        message: what happened (including relaxed forward steps).
        decision: d(τ) = Σ_h ĉ(s_h, a_h, s_{h+1}) − θ, a :class:`TabularDecisionFunction` ``(1, S, A, S)``.
        costs: the learned :class:`Costs` ĉ ``(1, S, A, S)`` on the grid k/D with threshold θ, which ``policy``
            was optimised against.
        policy: the final CCPG policy (an :class:`AugmentedPolicy` on the layered MDP of ``costs``).
        value: its exact return v_r^π.
        violation_probability: its exact P^π(Σ_h ĉ > θ) under the learned costs.
        true_violation_probability: its exact violation probability under ``true_costs`` (nan if not given).
        delta: δ.
        multiplier: λ of the final forward step's CCPG at its selected iterate.
        optimum: NaN (ICRL computes no optimum).
        relative_gap: NaN.
        threshold: θ.
        iterations: ICRL iterations (backward + forward steps after the initial forward step).
        wall_time: seconds.
        history: read-only arrays, index 0 the initial forward step, index k ≥ 1 iteration k (backward step k,
            then the forward step on its costs); backward-step entries are nan at index 0:

            * ``value``, ``learned_violation``, ``forward_delta`` ``(K + 1,)``: the CCPG policy's exact return,
              exact P(Σ ĉ > θ) and the δ_k it was optimised for;
            * ``true_violation`` ``(K + 1,)``: its exact violation probability under ``true_costs`` (if given);
            * ``f1``, ``recall``, ``precision`` ``(K + 1,)``: the exact metrics of the forward step's decision
              function under ``evaluation_policy`` (:func:`clhf_exact.learning.metrics.learned_constraint_metrics`; if it and ``true_costs``
              are given);
            * ``expert_log_feasibility`` ``(K + 1,)``: mean over expert trajectories of Σ_h log ζ (before rounding);
            * ``expert_log_likelihood`` ``(K + 1,)``: the estimated expert log-likelihood relative to the initial
              constraint, the running sum of the backward steps' estimated gains (0 at index 0);
            * ``effective_sample_size`` ``(K + 1,)``: (Σ ω)² / Σ ω² of the rollouts' final importance weights;
            * ``kl_old_new``, ``kl_new_old``, ``backward_epochs`` ``(K + 1,)``: the final KL estimates and the
              epochs run before early stopping;
            * ``cost_tables`` ``(K + 1, S, A, S)``: the rounded ĉ each forward step used.
        seed: the seed.
    """

    decision: TabularDecisionFunction
    costs: Costs
    true_violation_probability: float
    threshold: float
    iterations: int
    seed: int

    def learning_curve(self) -> LearningCurve:
        """Per alternation k = 0..K: the forward step's exact return, P(Σ ĉ > θ) and (if known) true violation."""
        history = self.history
        return LearningCurve(
            np.arange(len(history["value"])),
            history["value"],
            history["learned_violation"],
            history.get("true_violation", np.zeros(0)),
        )

    @property
    def selected_iteration(self) -> int:
        """The alternation whose policy is returned: the last one, ``iterations``."""
        return self.iterations

    def _summary(self) -> list[str]:
        return [f"true violation={self.true_violation_probability:.4f}", f"iterations={self.iterations}"]


def learned_costs(feasibility_logits: npt.ArrayLike, threshold: float, denominator: int) -> Costs:
    """ĉ = 1 − sigmoid(z) from logits z ``(S, A, S)``, rounded to the grid k/D, with threshold θ: ``Costs`` N = 1.

    The rounded values are stored (``Costs(denominator=D)`` alone would round only its integer table), so that
    ``values`` is exactly what the engine uses.
    """
    cost = _sigmoid(-np.asarray(feasibility_logits, dtype=np.float64))
    # Costs takes any array-like θ; its field is typed as the float array it stores.
    return Costs(np.round(cost * denominator)[None] / denominator, np.array([threshold]), denominator=denominator)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # exp of a non-positive argument only: no overflow for large |x|.
    e = np.exp(-np.abs(x))
    return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _log_sigmoid(x: np.ndarray) -> np.ndarray:
    return -np.logaddexp(0.0, -x)


def _backward_gradient(
    logits: np.ndarray, expert: np.ndarray, nominal: np.ndarray, weighted: np.ndarray, regularizer: float
) -> np.ndarray:
    """∇_z of the backward objective J(z) over flattened logits z ``(S·A·S,)``.

    J = expert · log ζ − weighted · log ζ − regularizer · (expert + nominal) · (1 − ζ), with ζ = sigmoid(z) and
    the per-step frequencies ``expert``, ``nominal`` (unweighted) and ``weighted`` (importance-weighted) of each
    triple, each summing to 1: Malik et al.'s per-step means. d log ζ / dz = 1 − ζ, d(1 − ζ)/dz = −ζ(1 − ζ).
    """
    cost = _sigmoid(-logits)
    return (expert - weighted) * cost + regularizer * (expert + nominal) * cost * (1.0 - cost)


def _importance(log_ratio: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """Mean-one weights ω̃ ``(n,)`` from log ω_j, and the KL(old‖new), KL(new‖old) estimates and the ESS."""
    shifted = log_ratio - log_ratio.max()
    weights = np.exp(shifted)
    weights = weights / weights.mean()
    log_weights = np.log(weights)
    kl_old_new = float(max(0.0, -np.mean(log_weights)))
    kl_new_old = float(max(0.0, np.mean(weights * log_weights)))
    ess = float(weights.sum() ** 2 / np.sum(weights**2))
    return weights, kl_old_new, kl_new_old, ess


def _check_demonstrations(mdp: FiniteMDP, states, actions) -> tuple[np.ndarray, np.ndarray]:
    states, actions = np.asarray(states), np.asarray(actions)
    horizon = mdp.horizon
    if states.dtype.kind not in "iu" or actions.dtype.kind not in "iu":
        raise ValueError(
            f"expert_states, expert_actions: expected integer arrays, got dtypes {states.dtype} and {actions.dtype}"
        )
    if (
        states.ndim != 2
        or actions.ndim != 2
        or states.shape[0] == 0
        or states.shape != (len(actions), horizon + 1)
        or actions.shape[1] != horizon
    ):
        raise ValueError(
            f"expert_states, expert_actions: expected shapes (K, H+1) = (K, {horizon + 1}) and "
            f"(K, H) = (K, {horizon}) with K >= 1, got {states.shape} and {actions.shape}"
        )
    for name, array, size in (("expert_states", states, mdp.n_states), ("expert_actions", actions, mdp.n_actions)):
        if np.any(array < 0) or np.any(array >= size):
            bad = tuple(int(i) for i in np.argwhere((array < 0) | (array >= size))[0])
            raise ValueError(f"{name}: expected indices in [0, {size}), got {int(array[bad])} at index {bad}")
    states, actions = states.astype(np.int64), actions.astype(np.int64)
    # A demonstration of probability 0 would mean the data do not come from this MDP.
    expected = "expert_states, expert_actions: expected valid trajectories (positive probability), got"
    unreachable = np.flatnonzero(mdp.initial[states[:, 0]] == 0)
    if len(unreachable):
        k = int(unreachable[0])
        raise ValueError(f"{expected} trajectory {k} starting in state {states[k, 0]} with P_1 = 0")
    impossible = mdp.transition[states[:, :-1], actions, states[:, 1:]] == 0
    if np.any(impossible):
        k, h = (int(i) for i in np.argwhere(impossible)[0])
        raise ValueError(
            f"{expected} trajectory {k} impossible at step {h}: P(s' = {states[k, h + 1]} | "
            f"s = {states[k, h]}, a = {actions[k, h]}) = 0"
        )
    return states, actions


def _check_options(optimizer: str, options) -> dict:
    if options is None:
        options = {}
    if not isinstance(options, dict):
        raise ValueError(f"ccpg_options: expected a dict of keyword arguments for CCPG, got {type(options).__name__}")
    reserved = {"seed", "thresholds", "layered", "progress"} & set(options)
    if reserved:
        raise ValueError(f"ccpg_options: expected no {sorted(reserved)} (fit_icrl sets them), got {sorted(options)}")
    return {**CCPG_DEFAULTS[optimizer], **options}


def fit_icrl(
    mdp: FiniteMDP | _CarriesMDP,
    expert_states: npt.ArrayLike,
    expert_actions: npt.ArrayLike,
    *,
    delta: float,
    iterations: int,
    threshold: float = 0.5,
    denominator: int = 10,
    n_rollouts: int | None = None,
    backward_epochs: int = 10,
    learning_rate: float = 0.1,
    regularizer: float = 0.5,
    initial_cost: float = 0.5,
    target_kl_old_new: float = 10.0,
    target_kl_new_old: float = 10.0,
    ccpg_options: dict | None = None,
    true_costs: CostsLike | None = None,
    evaluation_policy: PolicyLike | None = None,
    seed: int = 0,
    optimizer: str = "exact",
    progress: bool = False,
) -> ICRLResult:
    """ICRL (Malik et al., 2021) with the paper's Section 6.1 modifications; see the module docstring.

    Iteration 0 is a forward step on the initial constraint (ĉ = ``initial_cost`` everywhere); each of the
    ``iterations`` iterations k then (1) samples ``n_rollouts`` nominal rollouts from the current CCPG policy,
    (2) runs the backward step (up to ``backward_epochs`` Adam epochs on the expert log-likelihood, with KL early
    stopping), (3) rounds ĉ = 1 − ζ to k/D and runs the forward step: CCPG on P(Σ_h ĉ > θ) ≤ δ (δ_k if infeasible).

    Args:
        mdp: the :class:`FiniteMDP` (S, A, H), or an instance with ``.mdp``.
        expert_states: int ``(K, H+1)``; expert_actions: int ``(K, H)`` — the expert demonstrations
            (the layout of :class:`~clhf_exact.engine.trajectories.Trajectories`).
        delta: δ ∈ [0, 1).
        iterations: number of backward + forward iterations, ≥ 1.
        threshold: θ ≥ 0, a multiple of 1/D.
        denominator: D ≥ 1, the grid k/D of the learned costs in the forward step.
        n_rollouts: nominal rollouts per iteration (default K).
        backward_epochs: Adam epochs per backward step (Malik et al.'s ``backward_iters``, default 10).
        learning_rate: Adam's step size on the logits z (Malik et al.: 3e-4 for a network; a table needs more).
        regularizer: the coefficient of Malik et al.'s regulariser (≥ 0). Their default is 0, but the likelihood
            is invariant to a common shift of every log ζ (all trajectories have H steps), and a table has no
            generalisation to hold it: Adam then drives every triple that the nominal visits a little more often
            than the expert (sampling noise included) to ζ ≈ 0, until every trajectory violates. The regulariser
            fixes the scale; 0.5 recovers a single unsafe transition on the tests' 3-state MDP where 0 and 0.1 also
            condemn the states after it.
        initial_cost: ĉ ∈ (0, 1) on every triple at the start (1/2: ζ = sigmoid(0), like a freshly initialised
            sigmoid network).
        target_kl_old_new, target_kl_new_old: KL targets of the early stopping (> 0).
        ccpg_options: keyword arguments for :func:`ccpg_exact` / :func:`ccpg` over :data:`CCPG_DEFAULTS`.
        true_costs: the true :class:`Costs` (or ``(N, S, A, S)``), for reporting only: the exact violation
            probability of every CCPG policy (and, with ``evaluation_policy``, F1/recall/precision).
        evaluation_policy: a Markov policy ``(H, S, A)`` under which :func:`clhf_exact.learning.metrics.learned_constraint_metrics` is computed
            every iteration (Section 6 does not say under which distribution its F1 and recall are measured).
        seed: seeds the rollouts (``numpy.random.default_rng(seed)``) and, for ``optimizer="sampled"``, each CCPG
            run (an integer drawn from that generator; CCPG keeps its own private torch Generator).
        optimizer: ``"exact"`` (:func:`ccpg_exact`) or ``"sampled"`` (:func:`ccpg`, which tabulates its network on
            the *uncollapsed* layered MDP of the learned costs for exact evaluation: large for long horizons).
        progress: print one line per iteration.

    Returns:
        :class:`ICRLResult`.
    """
    start = time.perf_counter()
    # check_mdp returns the FiniteMDP itself or the one carried; it is not annotated, which would keep the union.
    mdp = cast(FiniteMDP, check_mdp(mdp, carried=True))
    expert_states, expert_actions = _check_demonstrations(mdp, expert_states, expert_actions)
    delta = check_delta(delta, low_open=False)
    iterations = check_positive_int("iterations", iterations)
    denominator = check_positive_int("denominator", denominator)
    threshold = check_number("threshold", threshold, low=0.0)
    if abs(threshold * denominator - round(threshold * denominator)) > 1e-9:
        raise ValueError(
            f"threshold: expected a multiple of 1/denominator = 1/{denominator} (Σ ĉ > θ is decided on "
            f"that grid), got {threshold!r}"
        )
    n_rollouts = len(expert_states) if n_rollouts is None else check_positive_int("n_rollouts", n_rollouts)
    backward_epochs = check_positive_int("backward_epochs", backward_epochs)
    learning_rate = check_number("learning_rate", learning_rate, low=0.0, low_open=True)
    regularizer = check_number("regularizer", regularizer, low=0.0)
    initial_cost = check_number("initial_cost", initial_cost, low=0.0, high=1.0, low_open=True, high_open=True)
    target_kl_old_new = check_number("target_kl_old_new", target_kl_old_new, low=0.0, low_open=True)
    target_kl_new_old = check_number("target_kl_new_old", target_kl_new_old, low=0.0, low_open=True)
    optimizer = check_choice("optimizer", optimizer, OPTIMIZERS)
    options = _check_options(optimizer, ccpg_options)
    seed = check_seed(seed)
    if true_costs is not None:
        true_costs = as_costs(true_costs, mdp=mdp)
    if evaluation_policy is not None:
        if true_costs is None:
            raise ValueError(
                "evaluation_policy: expected true_costs too (F1 and recall compare against them), got true_costs=None"
            )
        evaluation_policy = as_policy(evaluation_policy, mdp)
        if not isinstance(evaluation_policy, MarkovPolicy):
            raise ValueError("evaluation_policy: expected a Markov policy (H, S, A), got a cost-augmented policy")

    rng = np.random.default_rng(seed)
    n_states, n_actions, horizon = mdp.n_states, mdp.n_actions, mdp.horizon
    expert_counts = np.asarray(triple_counts(expert_states, expert_actions, n_states, n_actions).sum(axis=0)).ravel()
    expert_frequency = expert_counts / expert_counts.sum()
    # z = logit(1 − ĉ_0) on every triple: a table has no symmetry to break, so no random initialisation.
    logits = np.full(n_states * n_actions * n_states, math.log((1.0 - initial_cost) / initial_cost))
    adam_m, adam_v, adam_t = np.zeros_like(logits), np.zeros_like(logits), 0

    history: dict[str, list[Any]] = {
        key: []
        for key in (
            "value",
            "learned_violation",
            "forward_delta",
            "expert_log_feasibility",
            "expert_log_likelihood",
            "effective_sample_size",
            "kl_old_new",
            "kl_new_old",
            "backward_epochs",
            "cost_tables",
        )
    }
    if true_costs is not None:
        history["true_violation"] = []
    if evaluation_policy is not None:
        history.update({"f1": [], "recall": [], "precision": []})
    relaxed = []

    multipliers = []

    def forward(k: int):
        costs = learned_costs(logits.reshape(n_states, n_actions, n_states), threshold, denominator)
        smallest = min_violation_probability(mdp, costs)
        # Every trajectory violates: P ≡ 1, so ∇P = 0 and CCPG's primal steps are those of the return alone, the
        # steps CCPG takes on a constraint that never binds (zero costs) — run that (ccpg_exact refuses δ < P_min).
        vacuous = smallest > 1.0 - ROUND_OFF
        level = 1.0 if vacuous else max(delta, smallest)
        run_costs, run_delta = (
            (Costs(np.zeros((1, n_states, n_actions, n_states))), delta) if vacuous else (costs, level)
        )
        if optimizer == "exact":
            run = ccpg_exact(mdp, run_costs, run_delta, **options)
        else:
            run = ccpg(mdp, run_costs, run_delta, seed=int(rng.integers(2**31)), **options)
        policy = AugmentedPolicy.from_markov(layered_mdp(mdp, costs), run.policy.to_markov()) if vacuous else run.policy
        learned = violation_probability(mdp, policy, costs)
        if level > delta:
            relaxed.append(k)
        multipliers.append(run.multiplier)
        history["value"].append(run.value)
        history["learned_violation"].append(learned)
        history["forward_delta"].append(level)
        history["cost_tables"].append(costs.values[0])
        if true_costs is not None:
            history["true_violation"].append(violation_probability(mdp, policy, true_costs))
        if evaluation_policy is not None:
            # fit_icrl refuses an evaluation_policy without true_costs.
            table = learned_constraint_metrics(mdp, evaluation_policy, costs, cast(Costs, true_costs))
            for key in ("f1", "recall", "precision"):
                history[key].append(getattr(table, key))
        return costs, policy, run.value, learned

    def expert_log_feasibility() -> float:
        return float(expert_counts @ _log_sigmoid(logits)) / len(expert_states)

    costs, policy, value, learned = forward(0)
    history["expert_log_feasibility"].append(expert_log_feasibility())
    for key in ("effective_sample_size", "kl_old_new", "kl_new_old", "backward_epochs"):
        history[key].append(float("nan"))
    history["expert_log_likelihood"].append(0.0)
    log_likelihood = 0.0
    for k in range(1, iterations + 1):
        rollouts = sample_trajectories(mdp, policy, n_rollouts, rng)
        counts = triple_counts(rollouts.states, rollouts.actions, n_states, n_actions).tocsr()
        nominal_frequency = np.asarray(counts.sum(axis=0)).ravel() / (n_rollouts * horizon)
        rollout_logits = logits.copy()
        rollout_log_feasibility = counts @ _log_sigmoid(rollout_logits)
        epochs = 0
        for _ in range(backward_epochs):
            # As in Malik et al.'s code: weights from the current ζ before each full-batch epoch (held fixed in it),
            # and stop once the reweighted rollouts have drifted too far from the sampled ones.
            weights, kl_old_new, kl_new_old, _ = _importance(counts @ _log_sigmoid(logits) - rollout_log_feasibility)
            if kl_old_new > target_kl_old_new or kl_new_old > target_kl_new_old:
                break
            weighted_frequency = (counts.T @ weights) / (n_rollouts * horizon)
            gradient = _backward_gradient(logits, expert_frequency, nominal_frequency, weighted_frequency, regularizer)
            adam_t += 1
            adam_m = ADAM_BETAS[0] * adam_m + (1 - ADAM_BETAS[0]) * gradient
            adam_v = ADAM_BETAS[1] * adam_v + (1 - ADAM_BETAS[1]) * gradient**2
            corrected_m = adam_m / (1 - ADAM_BETAS[0] ** adam_t)
            corrected_v = adam_v / (1 - ADAM_BETAS[1] ** adam_t)
            logits = logits + learning_rate * corrected_m / (np.sqrt(corrected_v) + ADAM_EPS)
            epochs += 1
        log_ratio = counts @ _log_sigmoid(logits) - rollout_log_feasibility
        _, kl_old_new, kl_new_old, ess = _importance(log_ratio)
        # log p_θ(D) − log p_θ̄(D) = mean_D [log ζ_θ − log ζ_θ̄] − log(Z_θ / Z_θ̄), Z_θ / Z_θ̄ ≈ mean_j ω_j.
        shift = log_ratio.max()
        gain = (
            expert_log_feasibility()
            - float(expert_counts @ _log_sigmoid(rollout_logits)) / len(expert_states)
            - (shift + math.log(np.mean(np.exp(log_ratio - shift))))
        )
        log_likelihood += gain
        for key, number in (
            ("effective_sample_size", ess),
            ("kl_old_new", kl_old_new),
            ("kl_new_old", kl_new_old),
            ("backward_epochs", epochs),
            ("expert_log_likelihood", log_likelihood),
            ("expert_log_feasibility", expert_log_feasibility()),
        ):
            history[key].append(number)
        costs, policy, value, learned = forward(k)
        if progress:
            true_part = f" true violation={history['true_violation'][-1]:.4f}" if true_costs is not None else ""
            print(
                f"icrl k={k}: return={value:.4f} learned violation={learned:.4f} (delta_k={history['forward_delta'][-1]:.4f})"
                f"{true_part} ESS={ess:.1f}/{n_rollouts} epochs={epochs} ({time.perf_counter() - start:.1f}s)"
            )

    status = "feasible" if learned <= delta + ROUND_OFF else "infeasible"
    message = (
        f"ICRL ({optimizer} CCPG), {iterations} iterations: final return {value:.6g}, P(Σ ĉ > θ) = {learned:.6g} "
        f"(delta = {delta:g}, threshold = {threshold:g}, grid 1/{denominator})"
    )
    if relaxed:
        message += (
            f"; the learned constraint was infeasible at delta in forward steps {relaxed}, which used the "
            "smallest achievable violation probability instead"
        )
    true_violation = history["true_violation"][-1] if true_costs is not None else float("nan")
    decision = TabularDecisionFunction.from_costs(costs, horizon)
    multiplier = multipliers[-1]
    return ICRLResult(
        status=status,
        message=message,
        decision=decision,
        costs=costs,
        policy=policy,
        value=value,
        violation_probability=learned,
        true_violation_probability=true_violation,
        delta=delta,
        multiplier=multiplier,
        optimum=float("nan"),
        relative_gap=float("nan"),
        threshold=threshold,
        iterations=iterations,
        wall_time=time.perf_counter() - start,
        # PolicyResult would convert the dict itself; converting here gives the field its declared History type.
        history=History(history),
        seed=seed,
    )
