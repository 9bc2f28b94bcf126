"""Algorithm 1 (CCPG): the primal–dual policy gradient of Section 5, exactly and by sampling.

Both variants ascend the Lagrangian (3), L(π, λ) = v_r^π + λ (δ − P^π(ν(T) > 0)), with λ = softplus(η)
(line 12) and the dual update of line 17, η ← η − α (δ − P) softplus'(η), i.e. η grows while P > δ.

* :func:`ccpg_exact` — the *exact twin*: a tabular softmax policy π_h(a | s, C_h) over the nodes of the
  cost-augmented layered MDP (:mod:`clhf_exact.engine.augmented`); the q and P networks of lines 13–14 are replaced
  by their exact targets Q_h and P_h (Theorem 2) from backward induction, the sampled P of line 10 by the
  exact violation probability, so every iterate is evaluated exactly.
* :func:`ccpg` — the sampled algorithm in torch: π(a | h, s, C_h), q(h, s, a, C_h) and P(h, s, a, C_h)
  (sigmoid) networks fitted with the losses of lines 13–14 on vectorised rollouts (lines 3–10), the policy
  step of line 15 (with the Remark 2 baseline) or a PPO clipped surrogate, and λ by line 17; the learned
  policy is then tabulated on the uncollapsed layered MDP and evaluated exactly.

Shapes: S states, A actions, H horizon, N constraints, K episodes per batch (N_B of Algorithm 1).
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Protocol, cast

import numpy as np

from clhf_exact._validation import (
    ROUND_OFF,
    check_bool,
    check_choice,
    check_delta,
    check_mdp,
    check_number,
    check_positive_int,
    check_positive_number,
    check_seed,
)
from clhf_exact.costs import Costs, CostsLike, ThresholdsLike, as_costs
from clhf_exact.engine.augmented import LayeredMDP, build_layered_mdp, layered_mdp
from clhf_exact.engine.evaluation import (
    expected_return,
    node_distribution,
    return_values,
    violation_probability,
    violation_values,
)
from clhf_exact.engine.sampling import cumulative_rows, draw
from clhf_exact.learning.ppo import generalised_advantages, normalised_advantages, ppo_update
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, softmax
from clhf_exact.results import EMPTY_CURVE, LearningCurve, PolicyResult, relative_gap
from clhf_exact.solvers.optimal import solve_chance_constrained

if TYPE_CHECKING:

    class _CarriesMDP(Protocol):
        """What ``check_mdp(..., carried=True)`` accepts besides a FiniteMDP: an environment instance that carries
        its MDP as ``.mdp``, such as :func:`~clhf_exact.envs.frozen_lake.frozen_lake`'s."""

        @property
        def mdp(self) -> FiniteMDP: ...


def softplus(x: float) -> float:
    """λ = softplus(η) = ln(1 + e^η) (line 12), the multiplier kept positive."""
    return float(np.logaddexp(0.0, x))


def _sigmoid(x: float) -> float:
    return float(1.0 / (1.0 + np.exp(-x)))


def dual_step(eta: float, violation: float, delta: float, dual_learning_rate: float) -> float:
    """Line 17: η + α_λ (P − δ) softplus'(η), softplus' = sigmoid, with P the violation probability (exact, or a
    batch's fraction of violating episodes); λ = softplus(η) grows iff P > δ."""
    return float(eta + dual_learning_rate * (violation - delta) * _sigmoid(eta))


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True, repr=False)
class CCPGResult(PolicyResult):
    """The outcome of a CCPG run, evaluated exactly (a :class:`~clhf_exact.results.PolicyResult`).

    Attributes:
        status: ``"feasible"`` if the selected policy has exact P ≤ δ (+ round-off), else ``"infeasible"``.
        message: how the policy was selected.
        policy: the selected :class:`AugmentedPolicy`.
        value: its exact return v_r^π(P_1).
        violation_probability: its exact P^π(ν(T) > 0) under the costs CCPG optimised (``costs``; the
            history's monitored violation is the one under ``true_costs``, e.g. the true costs).
        delta: δ.
        multiplier: λ = softplus(η) at the selected iterate.
        optimum: the exact C-CMDP optimum (cost-augmented LP).
        relative_gap: ``(optimum − value) / |optimum|``.
        iterations: primal–dual iterations run (K of Algorithm 1).
        episodes: sampled episodes used (0 for the exact twin).
        wall_time: seconds.
        selected_iteration: the iteration whose policy was selected (−1 if none ran).
        history: per-iteration read-only arrays; keys depend on the variant (see the functions).
        seed: the seed.
    """

    policy: AugmentedPolicy
    iterations: int
    episodes: int
    selected_iteration: int
    seed: int

    def learning_curve(self) -> LearningCurve:
        """Exact return and violation per evaluated iterate: every iterate of the exact twin, every
        ``eval_every``-th of the sampled CCPG; ``true_violation`` under ``true_costs`` (empty if not given)."""
        history = self.history
        if not history:
            return EMPTY_CURVE
        return LearningCurve(
            history["iteration"],
            history["value"],
            history["violation_probability"],
            history.get("true_violation", np.zeros(0)),
        )

    def _summary(self) -> list[str]:
        return [f"multiplier={self.multiplier:.4g}", f"iterations={self.iterations}"]


class _Selection:
    """Section 6's model selection over exactly evaluated candidates ``(value, violation, policy, λ, iteration)``:
    ``best`` is the feasible one (P ≤ δ + round-off) of largest exact return, ``safest`` the least violating."""

    def __init__(self, delta: float) -> None:
        self.delta = delta
        self.best: tuple | None = None
        self.safest: tuple | None = None

    def offer(self, candidate: tuple) -> None:
        value, violation = candidate[0], candidate[1]
        if violation <= self.delta + ROUND_OFF and (self.best is None or value > self.best[0]):
            self.best = candidate
        if self.safest is None or violation < self.safest[1]:
            self.safest = candidate


def _selected(
    selection: _Selection, what: str, delta, optimum, iterations, episodes, start, history, seed
) -> CCPGResult:
    """The :class:`CCPGResult` of Section 6's model selection: the best feasible candidate, else the least violating."""
    best, safest = selection.best, selection.safest
    chosen = best if best is not None else safest
    assert chosen is not None  # ccpg_exact and ccpg always offer their final iterate
    value, violation, policy, lam, selected = chosen
    status = "feasible" if best is not None else "infeasible"
    message = (
        f"best feasible {what} (largest exact return with exact P ≤ δ)"
        if best is not None
        else f"no feasible {what}: least-violating one returned"
    )
    return CCPGResult(
        status=status,
        message=message,
        policy=policy,
        value=value,
        violation_probability=violation,
        delta=delta,
        multiplier=lam,
        optimum=optimum,
        relative_gap=relative_gap(optimum, value),
        iterations=iterations,
        episodes=episodes,
        wall_time=time.perf_counter() - start,
        selected_iteration=selected,
        history=history,
        seed=seed,
    )


#: Defaults of :func:`ccpg_exact` (those of ``benchmarks/ccpg.py``); on the paper's FrozenLake and its binding
#: variant (δ = 0.1) they reach the exact C-CMDP optimum within 1e-4 (relative) with exact P ≤ δ.
EXACT_ITERATIONS, EXACT_LEARNING_RATE, EXACT_DUAL_LEARNING_RATE = 300, 0.5, 20.0


def ccpg_exact(
    mdp: FiniteMDP | _CarriesMDP,
    costs: CostsLike,
    delta: float,
    thresholds: ThresholdsLike | None = None,
    *,
    iterations: int = EXACT_ITERATIONS,
    learning_rate: float = EXACT_LEARNING_RATE,
    dual_learning_rate: float = EXACT_DUAL_LEARNING_RATE,
    seed: int = 0,
    layered: LayeredMDP | None = None,
    true_costs: Costs | None = None,
    progress: bool = False,
) -> CCPGResult:
    """Algorithm 1 with exact gradients and exact violation probabilities (the exact twin).

    The policy is softmax over one logit row per node of ``layered`` (default: the collapsed layered MDP,
    where nodes whose outcome is already decided forget C_h, so all C_h of a decided (h, s) share logits;
    this loses nothing, since only the return matters there). Per iteration k:

    * lines 3–16, exactly: Q_h (return-to-go, the q target of line 13) and P_h (Theorem 2, the P target of
      line 14) by backward induction; the primal direction of line 15 with the Remark 2 baseline is
      A_h(x, a) = (Q_h − λ P_h)(x, a) − Σ_b π(b|x) (Q_h − λ P_h)(x, b).
    * line 19, policy step: natural gradient, logits[h][x] += learning_rate · A_h(x, ·). The plain gradient
      is μ_h(x) π(·|x) A_h(x, ·); dividing by the softmax Fisher information μ_h(x) (diag π − ππᵀ) per node
      gives A_h itself, which does not vanish on rarely-visited nodes (plain ascent is far too slow here).
      Unreached nodes (μ_h = 0) move too; that does not change v_r or P.
    * lines 10, 17, 19, dual step: η ← η + dual_learning_rate · (P − δ) · softplus'(η) with P exact.

    The returned policy is the best feasible iterate (largest exact return among iterates with exact
    P ≤ δ), the model-selection rule of Section 6; if none is feasible, the least-violating iterate.

    Example (the binding FrozenLake, δ = 0.1; about 3 s)::

        import clhf_exact as ce

        lake = ce.envs.frozen_lake_variant("binding")
        result = ce.ccpg_exact(lake.mdp, lake.costs, lake.delta)      # the defaults below
        result.value, result.violation_probability, result.relative_gap   # 29.0508, 0.0999, 3.4e-05

    Tuning: ``result.status == "infeasible"`` or a large ``relative_gap`` means the run has not converged; look
    at ``result.history``. If the violation probability oscillates around δ from one iterate to the next (λ
    overshoots), lower ``dual_learning_rate``; if it stays above δ while λ (``history["multiplier"]``) is still
    rising at the end, raise ``dual_learning_rate`` or ``iterations``. If the return creeps up slowly, raise
    ``learning_rate`` (the natural-gradient step moves each node's logits by ``learning_rate`` times its
    advantage, so its effect grows with the size of the return: the defaults suit returns of order 10–30, as on
    the lakes; scale it inversely for much larger or smaller returns); if the return jumps between iterates, lower
    it. ``iterations`` costs linearly.

    Args:
        mdp: the :class:`FiniteMDP` (S, A, H).
        costs: :class:`~clhf_exact.costs.Costs` or ``(N, S, A, S)``.
        delta: δ ∈ [0, 1).
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        iterations: K ≥ 1 (default 300).
        learning_rate: α of the natural-gradient policy step (default 0.5).
        dual_learning_rate: α of the η step (default 20).
        seed: only recorded (the exact twin starts from uniform logits and η = 0, line 1).
        layered: a layered MDP of (mdp, costs) to parameterise over (e.g. ``collapse=False``).
        true_costs: :class:`~clhf_exact.costs.Costs` (with thresholds) under which every iterate's exact
            violation probability is also recorded, not optimised — e.g. the true costs while CCPG optimises
            learned ones.
        progress: print exact return, violation and λ every 10% of the iterations.

    Returns:
        :class:`CCPGResult`; ``history`` has, per exact evaluation (every iterate here), ``iteration``, ``value``,
        ``violation_probability``, ``multiplier`` ``(K + 1,)``, and with ``true_costs`` ``true_violation``
        ``(K + 1,)``: the keys of :func:`ccpg`'s exact evaluations.
    """
    start = time.perf_counter()
    # check_mdp returns the FiniteMDP itself or the one carried; it is not annotated, which would keep the union.
    mdp = cast(FiniteMDP, check_mdp(mdp, carried=True))
    delta = check_delta(delta, low_open=False)
    iterations = check_positive_int("iterations", iterations)
    learning_rate = check_positive_number("learning_rate", learning_rate)
    dual_learning_rate = check_positive_number("dual_learning_rate", dual_learning_rate)
    seed = check_seed(seed)
    costs = as_costs(costs, thresholds, mdp)
    if layered is None:
        layered = layered_mdp(mdp, costs)
    elif (
        not isinstance(layered, LayeredMDP)
        or layered.mdp.fingerprint != mdp.fingerprint
        or layered.costs.fingerprint != costs.fingerprint
    ):
        raise ValueError("layered: expected a LayeredMDP built from this mdp and these costs")
    truth = _check_true_costs(true_costs, mdp)
    optimum = solve_chance_constrained(mdp, costs, delta, solver="DUAL").value

    logits = [np.zeros((size, mdp.n_actions)) for size in layered.layer_sizes[:-1]]
    eta = 0.0
    history: dict[str, list[float]] = {
        "iteration": [],
        "value": [],
        "violation_probability": [],
        "multiplier": [],
        **({} if truth is None else {"true_violation": []}),
    }
    selection = _Selection(delta)
    for k in range(iterations + 1):
        policy = AugmentedPolicy.from_logits(layered, logits)
        q_values, values = return_values(layered, policy)
        p_values, _ = violation_values(layered, policy)
        value = float(layered.initial @ values[0])
        violation = float(node_distribution(layered, policy)[-1][layered.violated].sum())
        lam = softplus(eta)
        for key, number in (
            ("iteration", k),
            ("value", value),
            ("violation_probability", violation),
            ("multiplier", lam),
        ):
            history[key].append(number)
        if truth is not None:
            history["true_violation"].append(violation_probability(mdp, policy, truth))
        selection.offer((value, violation, policy, lam, k))
        if progress and (k % max(1, iterations // 10) == 0 or k == iterations):
            print(f"ccpg_exact k={k}: return={value:.6f} violation={violation:.6f} lambda={lam:.4f}")
        if k == iterations:
            break
        for h in range(mdp.horizon):
            lagrangian = q_values[h] - lam * p_values[h]
            logits[h] = logits[h] + learning_rate * (
                lagrangian - np.sum(policy.probs[h] * lagrangian, axis=1, keepdims=True)
            )
        eta = dual_step(eta, violation, delta, dual_learning_rate)
    return _selected(selection, "iterate", delta, optimum, iterations, 0, start, history, seed)


def _check_true_costs(true_costs, mdp: FiniteMDP):
    if true_costs is None:
        return None
    if not isinstance(true_costs, Costs):
        raise ValueError(f"true_costs: expected None or a Costs with its thresholds, got {type(true_costs).__name__}")
    return as_costs(true_costs, None, mdp)


def _network(torch, n_inputs: int, hidden: int, n_outputs: int, generator):
    """A two-hidden-layer tanh MLP, initialised from the private ``generator``."""
    layers = [
        torch.nn.Linear(n_inputs, hidden),
        torch.nn.Tanh(),
        torch.nn.Linear(hidden, hidden),
        torch.nn.Tanh(),
        torch.nn.Linear(hidden, n_outputs),
    ]
    network = torch.nn.Sequential(*layers)
    with torch.no_grad():
        for layer in network:
            if isinstance(layer, torch.nn.Linear):
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.zero_()
        # A near-uniform initial policy, and initial q, P near 0 and 1/2.
        network[-1].weight.mul_(0.01)
    return network


def _cost_units(mdp: FiniteMDP, costs) -> np.ndarray:
    """max |c_n| over the valid triples, per constraint ``(N,)`` (1 for a cost that is 0 everywhere)."""
    magnitudes = np.abs(costs.values[:, mdp.valid]).max(axis=1)
    return np.where(magnitudes > 0, magnitudes, 1.0)


def _features(horizon: int, n_states: int, steps: np.ndarray, states: np.ndarray, margins: np.ndarray) -> np.ndarray:
    """Network input ``(M, H + S + N)``: one-hot h, one-hot s, and the margins (C_h − θ) / max |c_n| ``(M, N)``.

    In units of the largest cost a step of that cost moves the margin by ≤ 1, so the networks can resolve single
    steps; C_h / H (the former input) moved by 0.004 per danger step on the binding FrozenLake, and neither the
    policy nor P could tell how close a trajectory was to violating.
    """
    features = np.zeros((len(states), horizon + n_states + margins.shape[1]))
    rows = np.arange(len(states))
    features[rows, steps] = 1.0
    features[rows, horizon + states] = 1.0
    features[:, horizon + n_states :] = margins
    return features


def _tabulate(torch, network, layered: LayeredMDP, margins) -> AugmentedPolicy:
    """π(a | h, s, C_h) of ``network`` on every node of the uncollapsed ``layered`` (for exact evaluation).

    ``margins`` maps C_h ``(n, N)`` to the margin features of :func:`_features`, as in the rollouts.
    """
    mdp = layered.mdp

    def probabilities(h, states, cumulative):
        features = _features(mdp.horizon, mdp.n_states, np.full(len(states), h), states, margins(cumulative))
        with torch.no_grad():
            logits = network(torch.from_numpy(features).float()).double().numpy()
        # Softmax in float64: float32 rows miss the 1e-12-level sum check of AugmentedPolicy.
        return softmax(logits)

    return AugmentedPolicy.from_function(layered, probabilities)


def _categorical_terms(torch, policy_net, inputs, taken):
    """``rows -> (ln π(a_h | ·) of the taken actions, mean entropy per step)`` of the softmax policy on the pairs
    ``rows`` of ``inputs`` ``(M, H + S + N)`` and ``taken`` ``(M, 1)``; the entropy is an exploration bonus that
    Algorithm 1 does not have (weight 0 by default)."""

    def terms(rows):
        all_log_probs = torch.log_softmax(policy_net(inputs[rows]), dim=-1)
        return (
            all_log_probs.gather(1, taken[rows]).squeeze(1),
            -(all_log_probs.exp() * all_log_probs).sum(dim=1).mean(),
        )

    return terms


#: Advantage estimators of the policy step (see :func:`ccpg`).
ADVANTAGES = ("gae", "critic")


def ccpg(
    env_or_mdp: FiniteMDP | _CarriesMDP,
    costs: CostsLike,
    delta: float,
    thresholds: ThresholdsLike | None = None,
    *,
    iterations: int,
    batch_episodes: int,
    learning_rate: float = 1e-3,
    hidden: int = 64,
    seed: int = 0,
    ppo: bool = False,
    dual_learning_rate: float = 20.0,
    ppo_epochs: int = 4,
    ppo_clip: float = 0.2,
    entropy: float = 0.01,
    critic_steps: int = 20,
    eval_every: int = 10,
    progress: bool = False,
    advantage: str = "gae",
    gae: float = 0.8,
    minibatches: int = 10,
    true_costs: Costs | None = None,
) -> CCPGResult:
    """Algorithm 1 (CCPG) by sampling, in torch, with the learned policy evaluated exactly.

    Per iteration k (lines 2–19): K = ``batch_episodes`` episodes are rolled out in parallel from the MDP
    arrays (lines 3–9; numpy ``default_rng(seed)``), with exact integer cumulative costs so that the
    indicator P of line 10 is exact (ν = 0 is safe). Networks take one-hot h, one-hot s and the margins
    (C_h − θ) / max |c_n| (see :func:`_features`): π(· | h, s, C_h) (softmax), q(h, s, ·, C_h) and
    P(h, s, ·, C_h) (sigmoid), one output per action; q is learnt in units of H · max |r| so that its targets
    are O(1) whatever the return scale.

    * line 13: q minimises the mean of (q(h, s_h, a_h, C_h) − R_h)², R_h the sampled return-to-go;
    * line 14: P minimises the mean binary cross-entropy to the episode's indicator P;
      (``critic_steps`` Adam steps of both, on the whole batch);
    * line 15: the policy ascends mean_k Σ_h A_h ln π(a_h | ·) for the Lagrangian r − λP with the Remark 2
      baseline V_h = Σ_b π(b | ·)(q − λP)(b) (the critics on every action, not differentiated):

      - ``advantage="gae"`` (default): generalised advantage estimation (Schulman et al., 2016) with γ = 1,
        A_h = Σ_{l ≥ h} gae^{l−h} (r_l + V_{l+1} − V_l), V_H = −λ P: the sampled return-to-go and indicator
        stand in for q(a_h) and P(a_h), corrected by the critics' values of the states that follow
        (gae = 1: A_h = R_h − λP − V_h exactly; smaller gae trades variance for the critics' bias);
      - ``advantage="critic"``: line 15 as written, A_h = (q − λP)(a_h) − V_h. The critics are fitted on the
        taken actions only, their differences between actions are mostly fitting error, and on FrozenLake this
        estimator drives the policy to one state-independent action distribution and stalls (the reason GAE
        is the default);

      advantages are divided by their batch standard deviation (a positive rescaling: the direction of line
      15 is kept, the step no longer scales with λ and the returns). ``ppo=True`` replaces the step by the
      clipped surrogate of PPO, the variant the paper ran: ``ppo_epochs`` passes over ``minibatches``
      shuffled minibatches, clip ``ppo_clip``; ``ppo=False`` takes one step on the whole batch (line 19);
    * line 17: η ← η + dual_learning_rate · mean_k (P_k − δ) · softplus'(η), λ = softplus(η) (line 17 sums
      over the N_B episodes; the mean keeps the step independent of N_B);
    * line 19: Adam steps with ``learning_rate`` for the three networks (Algorithm 1 writes plain SGD;
      Adam is used for speed).

    Every ``eval_every`` iterations (and at the end) the policy is tabulated on the uncollapsed layered MDP
    and its exact return and violation probability (true costs) are computed. The returned policy is the
    best feasible one among these exact evaluations (largest exact return with exact P ≤ δ), else the
    least-violating one — selection uses the exact evaluation, an oracle a real run would replace by
    held-out rollouts. Nothing exact enters the updates.

    Args:
        env_or_mdp: a :class:`FiniteMDP`, or an instance with ``.mdp`` (e.g. :func:`frozen_lake`'s).
        costs: :class:`~clhf_exact.costs.Costs` or ``(N, S, A, S)``, the true costs c_n (all zero: P ≡ 0
            and ``ccpg`` is unconstrained PPO or policy gradient).
        delta: δ ∈ [0, 1).
        thresholds: θ ``(N,)``, overriding those of ``costs``.
        iterations: K of Algorithm 1 (line 2).
        batch_episodes: N_B, episodes per iteration.
        learning_rate: α for the networks.
        hidden: width of the two hidden layers.
        seed: seeds the rollouts and minibatches (numpy) and the network initialisation (private
            ``torch.Generator``).
        ppo: use the PPO-integrated variant.
        dual_learning_rate: α of the η step.
        ppo_epochs, ppo_clip: PPO passes per batch and clip range (``ppo=True`` only).
        entropy: weight of a per-step policy-entropy bonus (not in Algorithm 1; 0 reproduces it).
        critic_steps: Adam steps of lines 13–14 per batch (Algorithm 1: 1; more keeps q and P from lagging).
        eval_every: iterations between exact evaluations.
        progress: print each exact evaluation.
        advantage: ``"gae"`` or ``"critic"`` (above).
        gae: the GAE parameter in [0, 1] (``advantage="gae"`` only).
        minibatches: PPO minibatches per pass (``ppo=True`` only).
        true_costs: :class:`~clhf_exact.costs.Costs` under which each exact evaluation also records the
            violation probability (``true_violation``), e.g. the true costs when ``costs`` are learned.

    Returns:
        :class:`CCPGResult`. ``history`` has, per iteration ``(K,)``: ``sampled_return``,
        ``sampled_return_se``, ``sampled_violation``, ``sampled_violation_se``, ``multiplier``,
        ``episodes``; per exact evaluation: ``iteration``, ``value``, ``violation_probability`` and
        ``wall_time`` (seconds of rollouts and updates so far: setup and exact evaluations excluded), and with
        ``true_costs`` ``true_violation``.
    """
    import torch

    # These networks are tiny: intra-op threads only add contention (10x slower on a loaded 2-core box).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _ccpg(
            torch=torch,
            env_or_mdp=env_or_mdp,
            costs=costs,
            delta=delta,
            thresholds=thresholds,
            iterations=iterations,
            batch_episodes=batch_episodes,
            learning_rate=learning_rate,
            hidden=hidden,
            seed=seed,
            ppo=ppo,
            dual_learning_rate=dual_learning_rate,
            ppo_epochs=ppo_epochs,
            ppo_clip=ppo_clip,
            entropy=entropy,
            critic_steps=critic_steps,
            eval_every=eval_every,
            progress=progress,
            advantage=advantage,
            gae=gae,
            minibatches=minibatches,
            true_costs=true_costs,
        )
    finally:
        torch.set_num_threads(threads)


def _ccpg(
    *,
    torch,
    env_or_mdp,
    costs,
    delta,
    thresholds,
    iterations,
    batch_episodes,
    learning_rate,
    hidden,
    seed,
    ppo,
    dual_learning_rate,
    ppo_epochs,
    ppo_clip,
    entropy,
    critic_steps,
    eval_every,
    progress,
    advantage,
    gae,
    minibatches,
    true_costs,
) -> CCPGResult:
    start = time.perf_counter()
    mdp = check_mdp(env_or_mdp, carried=True)
    delta = check_delta(delta, low_open=False)
    iterations = check_positive_int("iterations", iterations)
    batch_episodes = check_positive_int("batch_episodes", batch_episodes, minimum=2)
    hidden = check_positive_int("hidden", hidden)
    ppo_epochs = check_positive_int("ppo_epochs", ppo_epochs)
    eval_every = check_positive_int("eval_every", eval_every)
    critic_steps = check_positive_int("critic_steps", critic_steps)
    minibatches = check_positive_int("minibatches", minibatches)
    learning_rate = check_positive_number("learning_rate", learning_rate)
    dual_learning_rate = check_positive_number("dual_learning_rate", dual_learning_rate)
    ppo_clip = check_positive_number("ppo_clip", ppo_clip)
    entropy = check_number("entropy", entropy, 0)
    gae = check_number("gae", gae, 0, 1)
    ppo = check_bool("ppo", ppo)
    advantage = check_choice("advantage", advantage, ADVANTAGES)
    seed = check_seed(seed)
    costs = as_costs(costs, thresholds, mdp)
    truth = _check_true_costs(true_costs, mdp)
    optimum = solve_chance_constrained(mdp, costs, delta, solver="DUAL").value
    exact_layered = build_layered_mdp(mdp, costs, collapse=False)

    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    horizon, n_states, n_actions, n_constraints = mdp.horizon, mdp.n_states, mdp.n_actions, costs.n_constraints
    n_inputs = horizon + n_states + n_constraints
    policy_net = _network(torch, n_inputs, hidden, n_actions, generator)
    q_net = _network(torch, n_inputs, hidden, n_actions, generator)
    p_net = _network(torch, n_inputs, hidden, n_actions, generator)
    optimisers = [torch.optim.Adam(net.parameters(), lr=learning_rate) for net in (policy_net, q_net, p_net)]
    initial_cdf, initial_last = cumulative_rows(mdp.initial)
    transition_cdf, transition_last = cumulative_rows(mdp.transition)
    integer_costs = np.moveaxis(costs.integer_values, 0, -1)  # (S, A, S, N)
    scale, limits = costs.scale, costs.integer_thresholds
    units = _cost_units(mdp, costs)

    def margins(cumulative: np.ndarray) -> np.ndarray:
        return (cumulative - costs.thresholds) / units

    # q learns R_h / (H · max |r|), targets in [−1, 1]: Adam's steps are then the right size for any reward scale.
    return_scale = horizon * float(np.abs(mdp.reward[mdp.valid]).max(initial=0.0)) or 1.0
    eta = 0.0
    history: dict[str, list[float]] = {
        key: []
        for key in (
            "sampled_return",
            "sampled_return_se",
            "sampled_violation",
            "sampled_violation_se",
            "multiplier",
            "episodes",
            "iteration",
            "value",
            "violation_probability",
            "wall_time",
            *(() if truth is None else ("true_violation",)),
        )
    }
    selection = _Selection(delta)
    steps = np.tile(np.arange(horizon), batch_episodes)
    n_pairs = batch_episodes * horizon
    training_time = 0.0

    def evaluate_exactly(k: int, lam: float):
        policy = _tabulate(torch, policy_net, exact_layered, margins)
        value = expected_return(mdp, policy)
        violation = violation_probability(mdp, policy, costs)
        for key, number in (
            ("iteration", k),
            ("value", value),
            ("violation_probability", violation),
            ("wall_time", training_time),
        ):
            history[key].append(number)
        if truth is not None:
            history["true_violation"].append(violation_probability(mdp, policy, truth))
        selection.offer((value, violation, policy, lam, k))
        if progress:
            print(
                f"ccpg k={k}: exact return={value:.4f} violation={violation:.4f} lambda={lam:.3f} "
                f"({training_time:.1f}s training, {time.perf_counter() - start:.1f}s in all)"
            )

    for k in range(iterations):
        lam = softplus(eta)
        if k % eval_every == 0:
            evaluate_exactly(k, lam)
        started = time.perf_counter()
        # Lines 3-9: K episodes in parallel.
        states = np.empty((batch_episodes, horizon + 1), dtype=np.int64)
        actions = np.empty((batch_episodes, horizon), dtype=np.int64)
        cumulative = np.zeros((batch_episodes, horizon + 1, n_constraints), dtype=np.int64)
        states[:, 0] = draw(
            np.broadcast_to(initial_cdf, (batch_episodes, n_states)), np.full(batch_episodes, initial_last), rng
        )
        for h in range(horizon):
            features = _features(
                horizon, n_states, np.full(batch_episodes, h), states[:, h], margins(cumulative[:, h] / scale)
            )
            with torch.no_grad():
                probs = softmax(policy_net(torch.from_numpy(features).float()).double().numpy())
            actions[:, h] = draw(*cumulative_rows(probs), rng)
            states[:, h + 1] = draw(
                transition_cdf[states[:, h], actions[:, h]], transition_last[states[:, h], actions[:, h]], rng
            )
            cumulative[:, h + 1] = cumulative[:, h] + integer_costs[states[:, h], actions[:, h], states[:, h + 1]]
        # Line 10: exact indicator and returns-to-go.
        violated = np.any(cumulative[:, -1] > limits, axis=1).astype(np.float64)
        rewards = mdp.reward[states[:, :-1], actions, states[:, 1:]]
        to_go = np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]
        totals = to_go[:, 0]
        for key, sample in (("sampled_return", totals), ("sampled_violation", violated)):
            history[key].append(float(sample.mean()))
            history[key + "_se"].append(float(sample.std(ddof=1) / np.sqrt(batch_episodes)))
        history["multiplier"].append(lam)
        history["episodes"].append((k + 1) * batch_episodes)

        # Lines 11-16 over all (episode, h) pairs at once, flattened episode-major: row = k · H + h.
        inputs = torch.from_numpy(
            _features(
                horizon,
                n_states,
                steps,
                states[:, :-1].ravel(),
                margins(cumulative[:, :-1].reshape(-1, n_constraints) / scale),
            )
        ).float()
        taken = torch.from_numpy(actions.ravel())[:, None]
        target_q = torch.from_numpy(to_go.ravel() / return_scale).float()
        target_p = torch.from_numpy(np.repeat(violated, horizon)).float()
        with torch.no_grad():
            lagrangian = q_net(inputs).double() * return_scale - lam * torch.sigmoid(p_net(inputs)).double()
            old_log_probs = torch.log_softmax(policy_net(inputs), dim=-1)
            baseline = (old_log_probs.exp().double() * lagrangian).sum(dim=1)
            if advantage == "gae":
                estimate = generalised_advantages(
                    rewards, baseline.numpy().reshape(batch_episodes, horizon), -lam * violated, gae
                ).ravel()
            else:
                estimate = (lagrangian.gather(1, taken).squeeze(1) - baseline).numpy()
            advantages = torch.from_numpy(normalised_advantages(estimate)).float()
            old_taken = old_log_probs.gather(1, taken).squeeze(1)
        for _ in range(critic_steps):
            q_loss = torch.mean((q_net(inputs).gather(1, taken).squeeze(1) - target_q) ** 2)
            p_loss = torch.nn.functional.binary_cross_entropy_with_logits(
                p_net(inputs).gather(1, taken).squeeze(1), target_p
            )
            for optimiser, loss in ((optimisers[1], q_loss), (optimisers[2], p_loss)):
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
        policy_terms = _categorical_terms(torch, policy_net, inputs, taken)
        if ppo:
            ppo_update(
                torch,
                policy_terms,
                old_taken,
                advantages,
                optimisers[0],
                rng,
                epochs=ppo_epochs,
                minibatches=minibatches,
                clip=ppo_clip,
                entropy=entropy,
            )
        else:
            log_probs, mean_entropy = policy_terms(torch.arange(n_pairs))
            # Σ_h over an episode, mean over the N_B episodes (line 19's Δπ / N_B).
            policy_loss = -(advantages * log_probs).sum() / batch_episodes - entropy * horizon * mean_entropy
            optimisers[0].zero_grad()
            policy_loss.backward()
            optimisers[0].step()
        # Line 17 with the batch's sampled P.
        eta = dual_step(eta, float(np.mean(violated)), delta, dual_learning_rate)
        training_time += time.perf_counter() - started
    evaluate_exactly(iterations, softplus(eta))

    return _selected(
        selection,
        "exactly-evaluated iterate",
        delta,
        optimum,
        iterations,
        iterations * batch_episodes,
        start,
        history,
        seed,
    )
