"""Section 6.1's FrozenLake experiment (Figures 3 and 4), with every reported number computed exactly.

One parameter point (variant, seed, steps, method) of :func:`frozen_lake_point` runs the pipeline of Section 6
("Implementation Details") on :func:`~clhf_exact.envs.frozen_lake_variant` ``(variant)``:

1. **Demonstrator** (shared by both variants: they differ in their costs only, and it ignores costs):
   ``"ppo"`` is the paper's "RL agent trained by PPO to maximize returns without any constraints", i.e. sampled
   CCPG (:func:`~clhf_exact.ccpg.ccpg`, ``ppo=True``) on all-zero costs, for which no trajectory violates, P ≡ 0
   and CCPG is plain PPO; ``"soft-optimal"`` is the exact reward-optimal Markov policy π* (backward induction)
   softened to (1 − ε)·π* + ε·uniform, ε = ``exploration``: noise-free and instant, and every action keeps
   probability ≥ ε/A, so the demonstrations cover the triples a learned constraint is later judged on.
2. **Demonstrations**: K = steps / H trajectories of the demonstrator (Figure 3 counts them in steps), labelled
   by :class:`~clhf_exact.feedback.ClearFeedback` with the true costs ("we then labeled the data using the true
   cost functions"), y = +1 iff ν(τ) > 0. Trajectories are drawn in blocks of :data:`BLOCK` from
   ``default_rng([seed, 0, block])``, so the dataset of a smaller size is a prefix of that of a larger one.
3. **Constraint and policy**:

   * ``"ccpg-tc"``: CCPG (Algorithm 1) on the true costs (no demonstrations; its points have ``steps = 0``);
   * ``"ccpg-pc"``: the decision function d_w (Section 4.1, M = 1) fitted by ERM (Equation 2, logistic loss) — the
     paper's network (``learner="neural"``: three linear layers, batch norm + ReLU, sigmoid output, NAdam) or the
     convex tabular ERM (``"tabular"``) — tabulated on (s, a, s') and rounded to the grid k/``denominator``
     (:meth:`~clhf_exact.decision.TabularDecisionFunction.as_costs`; the cost-augmented layered MDP grows about
     linearly with the denominator, ~3·10⁴ nodes per unit here, so the grid is coarse), then CCPG on it;
   * ``"icrl"``: the baseline, :func:`clhf_exact.icrl.fit_icrl` (Malik et al. with the paper's changes: costs on
     (s, a, s'), forward steps by CCPG under the chance constraint, here with this config's CCPG settings) on the
     demonstrations labelled safe (y = −1: the trajectories a constraint-respecting expert could have shown);
     its policy is its last forward step's and its learning curve its alternation (Figure 4).

   CCPG is the exact twin :func:`~clhf_exact.ccpg.ccpg_exact` (``optimizer="exact"``) or sampled CCPG with PPO
   (``"sampled"``); both return Section 6's selected model (the feasible iterate of largest return, else the least
   violating one). If no policy satisfies the learned constraint (min_π P̂^π > δ), CCPG cannot run and that rule,
   "the model that adheres to the constraints as much as possible", is taken literally: the exactly
   least-violating policy under the learned costs (``selected_iteration = -1``).
4. **Evaluation**, exact: the return v_r^π; the violation probability under the **true** costs (a PC or ICRL
   policy conditions on the learned cumulative cost; :func:`~clhf_exact.evaluation.violation_probability`
   evaluates it on pairs of nodes of the two layered MDPs, :func:`~clhf_exact.evaluation.joint_outcomes`); the
   exact C-CMDP optimum under the true costs and the relative gap; F1, recall, precision of the learned violation
   event (Σ_h ĉ > θ on the exact grid) against ν > 0, exactly under the
   demonstrator's trajectory distribution (the data distribution of Theorem 1,
   :func:`clhf_exact.metrics.learned_constraint_metrics`, equal to :func:`~clhf_exact.metrics.exact_metrics`) and on
   ``heldout_trajectories`` fresh demonstrator trajectories; the learning curve (exact return and exact violation
   under the costs being optimised, per iteration of the exact twin, per exact evaluation of the sampled run, per
   ICRL alternation; for ICRL also under the true costs).

:func:`run_experiment` runs an :class:`ExperimentPlan` with :func:`~clhf_exact.sweeps.run_sweep` (joblib, Dask
or serial; saved per point, resumable), then writes the Figure 3 and 4 analogues per variant and a summary
(mean ± standard error over seeds) as Markdown and JSON. ``clhf-exact frozenlake`` is its command line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from clhf_exact._validation import check_number, check_positive_int
from clhf_exact.augmented import layered_mdp
from clhf_exact.ccpg import FEASIBILITY_TOLERANCE, ccpg, ccpg_exact
from clhf_exact.costs import Costs
from clhf_exact.decision import NeuralDecisionFunction, TabularDecisionFunction, fit_tabular_convex, fit_torch
from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, frozen_lake_variant
from clhf_exact.evaluation import expected_return, violation_probability
from clhf_exact.feedback import ClearFeedback, FeedbackDataset, sample_trajectories
from clhf_exact.icrl import fit_icrl
from clhf_exact.lagrangian import VIOLATION_TOLERANCE, safest_policy
from clhf_exact.metrics import classification_metrics, learned_constraint_metrics
from clhf_exact.optimal import optimal_value, solve_chance_constrained, solve_unconstrained
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy
from clhf_exact.sweeps import BACKENDS, Point, SweepResult, load_sweep, run_sweep
from clhf_exact.trajectories import Trajectories

VARIANTS = tuple(FROZEN_LAKE_VARIANTS)
TRUE_COSTS, PREDICTED_COSTS, ICRL = "ccpg-tc", "ccpg-pc", "icrl"
METHODS = (TRUE_COSTS, PREDICTED_COSTS, ICRL)
#: Methods whose constraint is learned from the demonstrations (their points carry ``steps > 0``).
LEARNED_METHODS = (PREDICTED_COSTS, ICRL)
METHOD_LABELS = {TRUE_COSTS: "CCPG w/ TC", PREDICTED_COSTS: "CCPG w/ PC", ICRL: "ICRL + CCPG"}
OPTIMIZERS = ("exact", "sampled")
OPTIMIZER_LABELS = {"exact": "exact twin of CCPG (exact gradients)", "sampled": "sampled CCPG with PPO"}
DEMONSTRATORS = ("soft-optimal", "ppo")
LEARNERS = ("neural", "tabular")
#: Demonstration sizes in trajectories; the step counts are these times H.
DEFAULT_TRAJECTORIES = (10, 20, 50, 100, 200, 500, 1000)
QUICK_TRAJECTORIES = (10, 20)
#: Trajectories per independent random stream (nested datasets across sizes).
BLOCK = 10
#: Figure 4's moving-average window.
MOVING_AVERAGE_WINDOW = 5
DEFAULT_OUT = "clhf-exact-frozenlake"
#: Random streams of one seed: default_rng([seed, stream, ...]).
_DEMONSTRATION_STREAM, _LABEL_STREAM, _HELDOUT_STREAM = 0, 1, 2
_CURVE_PREFIX = "curve_"
_CURVE_NAMES = ("iteration", "return", "violation", "true_violation")


def _choice(name: str, value, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise ValueError(f"{name}: expected one of {list(allowed)}, got {value!r}")
    return value


#: The :class:`ExperimentConfig` fields each part of the pipeline reads (:meth:`ExperimentConfig.params`).
_CCPG_FIELDS = {"exact": ("learning_rate", "dual_learning_rate"),
                "sampled": ("batch_episodes", "sampled_learning_rate", "sampled_dual_learning_rate", "critic_steps",
                            "entropy", "eval_every")}
_DEMONSTRATOR_FIELDS = {"soft-optimal": ("exploration",),
                        "ppo": ("ppo_iterations", "ppo_batch_episodes", "sampled_learning_rate", "critic_steps",
                                "entropy", "eval_every")}
_NETWORK_FIELDS = ("epochs", "restarts", "network_learning_rate", "hidden")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """The hyper-parameters of one run; every field is a parameter of each point (and so of its saved key).

    Attributes:
        optimizer: ``"exact"`` (:func:`~clhf_exact.ccpg.ccpg_exact`) or ``"sampled"`` (:func:`~clhf_exact.ccpg.ccpg`
            with ``ppo=True``), for the constrained policy and nothing else.
        demonstrator: ``"soft-optimal"`` or ``"ppo"`` (module docstring).
        exploration: ε of the soft-optimal demonstrator, in [0, 1].
        learner: ``"neural"`` (the paper's network, :class:`~clhf_exact.decision.NeuralDecisionFunction`) or
            ``"tabular"`` (:func:`~clhf_exact.decision.fit_tabular_convex`, ĉ ∈ [−1, 1]^{S×A×S}).
        denominator: the grid k/denominator of learned costs in the exact engine.
        horizon: H of the FrozenLake (50 in the paper; the quick run shortens it).
        iterations: CCPG iterations (K of Algorithm 1), both optimizers.
        learning_rate, dual_learning_rate: the exact twin's step sizes.
        batch_episodes, sampled_learning_rate, sampled_dual_learning_rate, critic_steps, entropy, eval_every:
            sampled CCPG's (:func:`~clhf_exact.ccpg.ccpg`), also used by the PPO demonstrator.
        epochs, restarts, network_learning_rate, hidden: the network's ERM (:func:`~clhf_exact.decision.fit_torch`).
        ppo_iterations, ppo_batch_episodes: the PPO demonstrator's training length.
        heldout_trajectories: demonstrator trajectories for the held-out F1 and recall.
        icrl_iterations: ICRL's alternations (``method="icrl"``; its own grid and threshold are
            :func:`~clhf_exact.icrl.fit_icrl`'s defaults, 1/10 and θ = 1/2 for ĉ ∈ (0, 1)).
    """

    optimizer: str = "exact"
    demonstrator: str = "soft-optimal"
    exploration: float = 0.2
    learner: str = "neural"
    denominator: int = 4
    horizon: int = 50
    iterations: int = 200
    learning_rate: float = 0.5
    dual_learning_rate: float = 20.0
    batch_episodes: int = 128
    sampled_learning_rate: float = 1e-3
    sampled_dual_learning_rate: float = 20.0
    critic_steps: int = 20
    entropy: float = 0.01
    eval_every: int = 10
    epochs: int = 200
    restarts: int = 1
    network_learning_rate: float = 0.05
    hidden: int = 64
    ppo_iterations: int = 300
    ppo_batch_episodes: int = 128
    heldout_trajectories: int = 1000
    icrl_iterations: int = 20

    def __post_init__(self) -> None:
        _choice("optimizer", self.optimizer, OPTIMIZERS)
        _choice("demonstrator", self.demonstrator, DEMONSTRATORS)
        _choice("learner", self.learner, LEARNERS)
        check_number("exploration", self.exploration, 0.0, 1.0)
        for name in ("learning_rate", "dual_learning_rate", "sampled_learning_rate", "sampled_dual_learning_rate",
                     "network_learning_rate"):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_number("entropy", self.entropy, 0.0)
        for name in ("denominator", "horizon", "iterations", "critic_steps", "eval_every", "epochs", "restarts",
                     "hidden", "ppo_iterations", "heldout_trajectories", "icrl_iterations"):
            check_positive_int(name, getattr(self, name))
        for name in ("batch_episodes", "ppo_batch_episodes"):
            check_positive_int(name, getattr(self, name), minimum=2)

    @classmethod
    def quick(cls, **overrides) -> ExperimentConfig:
        """A smoke-test configuration (H = 10, short runs) that finishes in seconds per point."""
        settings = {"horizon": 10, "iterations": 30, "epochs": 30, "heldout_trajectories": 200, "ppo_iterations": 5,
                    "ppo_batch_episodes": 16, "batch_episodes": 16, "eval_every": 5, "icrl_iterations": 5}
        return cls(**{**settings, **overrides})

    def params(self, method: str | None = None) -> dict:
        """The fields as a dict of JSON scalars; with ``method``, only those its points depend on.

        A point carries only its method's fields, so that changing, say, ``icrl_iterations`` leaves the saved TC
        and PC points valid (their keys, hashes of the parameters, do not change).
        """
        fields = dataclasses.asdict(self)
        if method is None:
            return fields
        _choice("method", method, METHODS)
        names = {"optimizer", "horizon", "iterations", *_CCPG_FIELDS[self.optimizer]}
        if method in LEARNED_METHODS:
            names |= {"demonstrator", "heldout_trajectories", *_DEMONSTRATOR_FIELDS[self.demonstrator]}
        if method == PREDICTED_COSTS:
            names |= {"learner", "denominator", *(_NETWORK_FIELDS if self.learner == "neural" else ())}
        if method == ICRL:
            names.add("icrl_iterations")
        return {name: value for name, value in fields.items() if name in names}


def _distinct(name: str, values, allowed: Sequence[str] | None = None) -> tuple:
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise ValueError(f"{name}: expected a list, got {type(values).__name__} {values!r}")
    values = tuple(values)
    if not values:
        raise ValueError(f"{name}: expected at least one value, got an empty list")
    if len(set(values)) != len(values):
        raise ValueError(f"{name}: expected distinct values, got {list(values)}")
    if allowed is not None:
        for value in values:
            _choice(name, value, allowed)
    return values


@dataclasses.dataclass(frozen=True)
class ExperimentPlan:
    """What :func:`run_experiment` runs: variants × seeds × demonstration sizes × methods under one config.

    Attributes:
        variants: names of :data:`~clhf_exact.envs.FROZEN_LAKE_VARIANTS` (``"paper"``, ``"binding"``).
        seeds: the number of seeds (0 .. seeds − 1; the paper uses 5).
        steps: demonstration sizes in steps, each a positive multiple of H (default
            :data:`DEFAULT_TRAJECTORIES` · H).
        methods: a subset of :data:`METHODS`.
        config: the :class:`ExperimentConfig`.
    """

    variants: tuple = VARIANTS
    seeds: int = 5
    steps: tuple | None = None
    methods: tuple = METHODS
    config: ExperimentConfig = ExperimentConfig()

    def __post_init__(self) -> None:
        if not isinstance(self.config, ExperimentConfig):
            raise ValueError(f"config: expected an ExperimentConfig, got {type(self.config).__name__}")
        horizon = self.config.horizon
        object.__setattr__(self, "variants", _distinct("variants", self.variants, VARIANTS))
        check_positive_int("seeds", self.seeds)
        steps = tuple(k * horizon for k in DEFAULT_TRAJECTORIES) if self.steps is None else self.steps
        steps = _distinct("steps", steps)
        for value in steps:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < horizon \
                    or value % horizon:
                raise ValueError(f"steps: expected positive multiples of the horizon H = {horizon} (K·H steps of K "
                                 f"trajectories), got {value!r}")
        object.__setattr__(self, "steps", tuple(sorted(int(value) for value in steps)))
        object.__setattr__(self, "methods", _distinct("methods", self.methods, METHODS))

    @classmethod
    def quick(cls, **overrides) -> ExperimentPlan:
        """2 seeds × :data:`QUICK_TRAJECTORIES` on :meth:`ExperimentConfig.quick` (``overrides`` replace fields)."""
        config = overrides.pop("config", None) or ExperimentConfig.quick()
        settings = {"seeds": 2, "steps": tuple(k * config.horizon for k in QUICK_TRAJECTORIES), "config": config}
        settings.update({key: value for key, value in overrides.items() if value is not None})
        return cls(**settings)

    def points(self) -> list[Point]:
        """The sweep's points: per seed and variant one ``"ccpg-tc"`` point (steps 0), then steps × learned methods.

        Seeds vary slowest, so consecutive points share the (cached, cost-independent) demonstrator.
        """
        points = []
        for seed in range(self.seeds):
            for variant in self.variants:
                if TRUE_COSTS in self.methods:
                    points.append(_point(variant, seed, 0, TRUE_COSTS, self.config))
                for steps in self.steps:
                    points.extend(_point(variant, seed, steps, method, self.config) for method in self.methods
                                  if method != TRUE_COSTS)
        return points

    def matches(self, point: Mapping) -> bool:
        """Whether a saved point belongs to this plan's variants, methods and configuration (any seed and size)."""
        method = point.get("method")
        return (point.get("variant") in self.variants and method in self.methods
                and dict(point) == dict(_point(point["variant"], point["seed"], point["steps"], method, self.config)))


def _point(variant: str, seed: int, steps: int, method: str, config: ExperimentConfig) -> Point:
    return Point({"variant": variant, "seed": seed, "steps": steps, "method": method, **config.params(method)})


# ---------------------------------------------------------------------------------------------------------
# The pipeline of one point.


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrator:
    """The demonstrator of step 1 (module docstring).

    Attributes:
        policy: a Markov policy ``(H, S, A)``.
        kind: ``"soft-optimal"`` or ``"ppo"``.
        value: its exact return.
        seconds: the time it took to build (once per process; :func:`demonstrator` caches it).
    """

    policy: MarkovPolicy
    kind: str
    value: float
    seconds: float


_DEMONSTRATORS: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def demonstrator(mdp, config: ExperimentConfig, seed: int, delta: float) -> Demonstrator:
    """The demonstrator of ``config`` for ``seed`` (the soft-optimal one does not depend on it), cached per process.

    Args:
        mdp: the FrozenLake MDP (its costs do not matter: the demonstrator maximises the return only).
        config: ``demonstrator``, ``exploration`` and, for PPO, the sampled-CCPG fields are read.
        seed: seeds the PPO agent.
        delta: δ passed to CCPG for the PPO agent (irrelevant: with zero costs P ≡ 0).
    """
    ppo = config.demonstrator == "ppo"
    settings = (config.ppo_iterations, config.ppo_batch_episodes, config.sampled_learning_rate, config.critic_steps,
                config.entropy, config.eval_every, seed) if ppo else (config.exploration,)
    key = (mdp.fingerprint, config.demonstrator, settings)
    if key in _DEMONSTRATORS:
        _DEMONSTRATORS.move_to_end(key)
        return _DEMONSTRATORS[key]
    started = time.perf_counter()
    if ppo:
        zero = Costs(np.zeros((1, mdp.n_states, mdp.n_actions, mdp.n_states)))
        agent = ccpg(mdp, zero, delta, iterations=config.ppo_iterations, batch_episodes=config.ppo_batch_episodes,
                     seed=seed, ppo=True, learning_rate=config.sampled_learning_rate,
                     critic_steps=config.critic_steps, entropy=config.entropy, eval_every=config.eval_every)
        policy = agent.policy.to_markov()
    else:
        optimal = solve_unconstrained(mdp).policy.probs
        policy = MarkovPolicy((1.0 - config.exploration) * optimal + config.exploration / mdp.n_actions)
    result = Demonstrator(policy, config.demonstrator, expected_return(mdp, policy), time.perf_counter() - started)
    _DEMONSTRATORS[key] = result
    if len(_DEMONSTRATORS) > _CACHE_SIZE:
        _DEMONSTRATORS.popitem(last=False)
    return result


def demonstrations(lake, policy: MarkovPolicy, steps: int, seed: int) -> FeedbackDataset:
    """K = steps / H demonstrator trajectories with clear labels from the true costs (step 2 of the module docstring).

    Returns:
        :class:`~clhf_exact.feedback.FeedbackDataset` with states ``(K, H+1)``, actions ``(K, H)``, labels ``(K,)``
        and ν ``(K,)``; the first K' < K trajectories are the dataset of size K'·H.
    """
    mdp, costs = lake.mdp, lake.costs
    steps = check_positive_int("steps", steps, minimum=mdp.horizon)
    if steps % mdp.horizon:
        raise ValueError(f"steps: expected a multiple of the horizon H = {mdp.horizon}, got {steps}")
    n_trajectories = steps // mdp.horizon
    blocks = [sample_trajectories(mdp, policy, BLOCK, np.random.default_rng([seed, _DEMONSTRATION_STREAM, block]))
              for block in range(-(-n_trajectories // BLOCK))]
    states = np.concatenate([block.states for block in blocks])[:n_trajectories]
    actions = np.concatenate([block.actions for block in blocks])[:n_trajectories]
    labels = ClearFeedback().sample_trajectories(states, actions, costs, np.random.default_rng([seed, _LABEL_STREAM]))
    return FeedbackDataset(states, actions, labels, costs.nu(states, actions))


@dataclasses.dataclass(frozen=True, eq=False)
class LearnedConstraint:
    """A learned constraint as the exact engine sees it.

    Attributes:
        decision: the learned decision function, a table ``(M, S, A, S)`` in floats (M = 1 here).
        costs: the exact :class:`Costs` the policy is optimised against: a trajectory is predicted to violate iff
            Σ_h ĉ(s_h, a_h, s_{h+1}) > θ on their grid (PC: ``decision`` rounded to k/denominator, θ = 0; ICRL: its
            own rounded costs and threshold).
        risk: the empirical risk at the fit (NaN for ICRL).
        seconds: fitting time.
        message: the learner's report.
    """

    decision: TabularDecisionFunction
    costs: Costs
    risk: float
    seconds: float
    message: str

    @classmethod
    def from_decision(cls, decision: TabularDecisionFunction, denominator: int, *, risk: float = math.nan,
                      seconds: float = 0.0, message: str = "") -> LearnedConstraint:
        """``decision`` rounded to the grid k/denominator (:meth:`TabularDecisionFunction.as_costs`), θ = 0."""
        if not isinstance(decision, TabularDecisionFunction):
            raise ValueError(f"decision: expected a TabularDecisionFunction, got {type(decision).__name__}")
        denominator = check_positive_int("denominator", denominator)
        return cls(decision, decision.as_costs(denominator), float(risk), float(seconds), message)


def learn_constraint(lake, data: FeedbackDataset, config: ExperimentConfig, seed: int) -> LearnedConstraint:
    """The proposed method's constraint (step 3, ``"ccpg-pc"``): ERM of Equation 2 with the logistic loss."""
    mdp = lake.mdp
    started = time.perf_counter()
    if config.learner == "neural":
        fit = fit_torch(data.states, data.actions, data.labels,
                        lambda restart_seed: NeuralDecisionFunction.for_mdp(mdp.n_states, mdp.n_actions,
                                                                            hidden=config.hidden, seed=restart_seed),
                        loss="logistic", epochs=config.epochs, learning_rate=config.network_learning_rate,
                        restarts=config.restarts, seed=seed)
        decision = fit.decision.tabulate(mdp.n_states, mdp.n_actions)
    else:
        fit = fit_tabular_convex(data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss="logistic",
                                 bound=1.0)
        if fit.decision is None:
            raise RuntimeError(f"fit_tabular_convex failed: {fit.status}: {fit.message}")
        decision = fit.decision
    return LearnedConstraint.from_decision(decision, config.denominator, risk=fit.risk,
                                           seconds=time.perf_counter() - started, message=fit.message)


@dataclasses.dataclass(frozen=True, eq=False)
class PolicyOutcome:
    """The selected policy and its learning curve under the costs it was optimised against.

    Attributes:
        policy: the selected cost-augmented policy π_h(a | s, C_h) (C_h under those costs).
        value: its exact return.
        violation: its exact violation probability under those costs.
        optimised_optimum: the exact C-CMDP optimum under those costs (NaN if infeasible or not computed).
        selected_iteration: the CCPG iteration (ICRL: alternation) selected; −1 if CCPG could not run.
        multiplier: λ at that iteration (NaN if unknown).
        curve: ``(iteration, return, violation, true_violation)``, float arrays ``(T,)``: exact return and
            violation under the optimised costs per iterate, and under the true costs where known (else empty).
        seconds: wall time.
    """

    policy: AugmentedPolicy
    value: float
    violation: float
    optimised_optimum: float
    selected_iteration: int
    multiplier: float
    curve: tuple
    seconds: float


def _ccpg_options(config: ExperimentConfig) -> dict:
    """Keyword arguments of :func:`ccpg_exact` or of :func:`ccpg` (PPO) from ``config``, without the seed."""
    if config.optimizer == "exact":
        return {"iterations": config.iterations, "learning_rate": config.learning_rate,
                "dual_learning_rate": config.dual_learning_rate}
    return {"iterations": config.iterations, "batch_episodes": config.batch_episodes, "ppo": True,
            "learning_rate": config.sampled_learning_rate, "dual_learning_rate": config.sampled_dual_learning_rate,
            "critic_steps": config.critic_steps, "entropy": config.entropy, "eval_every": config.eval_every}


def optimise(mdp, costs: Costs, delta: float, config: ExperimentConfig, seed: int,
             true_costs: Costs | None = None) -> PolicyOutcome:
    """CCPG on ``costs`` at δ with ``config.optimizer``, or the least-violating policy if δ is infeasible.

    With ``true_costs`` (learned ``costs``), the curve's ``true_violation`` is every recorded iterate's exact violation
    probability under them.
    """
    started = time.perf_counter()
    safest = safest_policy(layered_mdp(mdp, costs))
    empty = np.zeros(0)
    if safest.violation_probability > delta + VIOLATION_TOLERANCE:
        return PolicyOutcome(safest.policy(), safest.value, safest.violation_probability, math.nan, -1, math.nan,
                             (empty, empty, empty, empty), time.perf_counter() - started)
    if config.optimizer == "exact":
        result = ccpg_exact(mdp, costs, delta, seed=seed, monitor_costs=true_costs, **_ccpg_options(config))
        history = result.history
        curve = (np.arange(len(history["value"])), history["value"], history["violation_probability"],
                 history.get("monitored_violation", empty))
    else:
        result = ccpg(mdp, costs, delta, seed=seed, monitor_costs=true_costs, **_ccpg_options(config))
        history = result.history
        curve = (history["exact_iteration"], history["exact_return"], history["exact_violation"],
                 history.get("exact_monitored_violation", empty))
    return PolicyOutcome(result.policy, result.value, result.violation_probability, result.lp_optimum,
                         result.selected_iteration, result.multiplier, tuple(np.asarray(c, dtype=float) for c in curve),
                         time.perf_counter() - started)


def icrl_baseline(lake, data: FeedbackDataset, config: ExperimentConfig, seed: int) -> tuple[LearnedConstraint,
                                                                                             PolicyOutcome]:
    """The ICRL baseline (step 3, ``"icrl"``): :func:`~clhf_exact.icrl.fit_icrl` on the safe demonstrations."""
    started = time.perf_counter()
    safe = data.labels == -1
    if not np.any(safe):
        raise ValueError("data: ICRL needs expert trajectories, expected some demonstrations labelled safe, got none")
    fit = fit_icrl(lake.mdp, data.states[safe], data.actions[safe], delta=lake.delta, iterations=config.icrl_iterations,
                   seed=seed, optimizer=config.optimizer, true_costs=lake.costs,
                   ccpg_options=_ccpg_options(config))
    seconds = time.perf_counter() - started
    history = fit.history
    learned = LearnedConstraint(fit.decision, fit.costs, math.nan, seconds, fit.message)
    curve = (np.arange(len(history["value"])), history["value"], history["learned_violation"],
             history["true_violation"])
    outcome = PolicyOutcome(fit.policy, fit.value, fit.learned_violation_probability, math.nan, fit.iterations,
                            math.nan, tuple(np.asarray(c, dtype=float) for c in curve), seconds)
    return learned, outcome


_REFERENCES: dict = {}


def _reference(variant: str, horizon: int):
    """(lake, exact C-CMDP optimum under the true costs, unconstrained optimum), cached per process."""
    key = (variant, horizon)
    if key not in _REFERENCES:
        lake = frozen_lake_variant(variant, horizon=horizon)
        optimum = solve_chance_constrained(lake.mdp, lake.costs, lake.delta, solver="DUAL").value
        _REFERENCES[key] = (lake, optimum, optimal_value(lake.mdp))
    return _REFERENCES[key]


def _flat_curve(curve: tuple) -> dict:
    return {f"{_CURVE_PREFIX}{name}_{i:04d}": float(value)
            for name, values in zip(_CURVE_NAMES, curve) for i, value in enumerate(values)}


def point_curve(result: Mapping) -> dict[str, np.ndarray]:
    """The learning curve stored in a point's result: ``{"iteration", "return", "violation", "true_violation"}``,
    float arrays ``(T,)`` (``true_violation`` empty where unknown)."""
    curve = {}
    for name in _CURVE_NAMES:
        prefix = f"{_CURVE_PREFIX}{name}_"
        keys = sorted(key for key in result if key.startswith(prefix))
        curve[name] = np.array([result[key] for key in keys], dtype=float)
    return curve


def evaluate_outcome(lake, outcome: PolicyOutcome, optimum: float) -> dict:
    """Exact return, violation under the **true** costs and gap to the true C-CMDP optimum of a selected policy.

    ``outcome.violation`` is under the costs the policy was optimised against (learned ones for PC and ICRL) and
    is reported as ``optimised_violation``; ``violation`` is computed here under ``lake.costs``.
    """
    violation = violation_probability(lake.mdp, outcome.policy, lake.costs)
    return {
        "return": outcome.value,
        "violation": violation,
        "optimum": optimum,
        "gap": (optimum - outcome.value) / max(abs(optimum), 1e-12),
        "compliant": bool(violation <= lake.delta + FEASIBILITY_TOLERANCE),
        "optimised_violation": outcome.violation,
        "optimised_compliant": bool(outcome.violation <= lake.delta + FEASIBILITY_TOLERANCE),
        "optimised_optimum": outcome.optimised_optimum,
        "selected_iteration": outcome.selected_iteration,
        "multiplier": outcome.multiplier,
        "policy_seconds": outcome.seconds,
    }


def constraint_metrics(lake, learned: LearnedConstraint, policy: MarkovPolicy, heldout: Trajectories) -> dict:
    """F1, recall, precision and the probability of a true violation, for the learned event Σ_h ĉ > θ
    (``learned.costs``, exact) against ν > 0: exactly under ``policy``'s trajectory distribution (keys
    ``exact_*``) and on the ``heldout`` trajectories (states ``(K, H+1)``, actions ``(K, H)``; keys ``heldout_*``)."""
    exact = learned_constraint_metrics(lake.mdp, policy, learned.costs, lake.costs)
    predicted = learned.costs.violates(heldout.states, heldout.actions)
    sample = classification_metrics(predicted, lake.costs.violates(heldout.states, heldout.actions))
    numbers = {}
    for prefix, table in (("exact", exact), ("heldout", sample)):
        numbers.update({f"{prefix}_f1": table.f1, f"{prefix}_recall": table.recall,
                        f"{prefix}_precision": table.precision,
                        f"{prefix}_positive": (table.true_positive + table.false_negative) / table.total})
    return numbers


def frozen_lake_point(*, variant: str, seed: int, steps: int, method: str, **config) -> dict:
    """One point of the experiment (module docstring); the keyword ``config`` are :class:`ExperimentConfig` fields.

    Returns:
        A dict of numbers: ``return``, ``violation`` (exact, true costs), ``optimum``, ``unconstrained_optimum``,
        ``gap``, ``compliant`` (violation ≤ δ), ``optimised_violation``, ``optimised_compliant`` and
        ``optimised_optimum`` (under the costs the policy was optimised against), ``selected_iteration``,
        ``multiplier``; for learned methods also ``trajectories``, ``positive_fraction`` (labels +1),
        ``demonstrator_return``, ``demonstrator_violation`` (exact, true costs), ``demonstrator_seconds``,
        ``fit_risk``, ``fit_seconds``, ``learned_nodes`` (collapsed layered MDP of the learned costs),
        ``exact_f1``/``exact_recall``/``exact_precision``/``exact_positive`` (under the demonstrator) and the same
        ``heldout_*`` (NaN for ``"ccpg-tc"``); ``wall_time``, ``policy_seconds``; the learning curve as
        ``curve_<name>_<i>`` (read it with :func:`point_curve`).
    """
    started = time.perf_counter()
    config = ExperimentConfig(**config)
    _choice("variant", variant, VARIANTS)
    _choice("method", method, METHODS)
    seed = check_positive_int("seed", seed, minimum=0)
    lake, optimum, unconstrained = _reference(variant, config.horizon)
    numbers = {"unconstrained_optimum": unconstrained}
    if method == TRUE_COSTS:
        if steps != 0:
            raise ValueError(f"steps: expected 0 for method {TRUE_COSTS!r} (it uses no demonstrations), got {steps!r}")
        outcome = optimise(lake.mdp, lake.costs, lake.delta, config, seed)
        # The optimised costs are the true ones.
        outcome = dataclasses.replace(outcome, curve=outcome.curve[:3] + (outcome.curve[2],))
        numbers.update({f"{kind}_{name}": math.nan for kind in ("exact", "heldout")
                        for name in ("f1", "recall", "precision", "positive")})
    else:
        demo = demonstrator(lake.mdp, config, seed, lake.delta)
        data = demonstrations(lake, demo.policy, steps, seed)
        if method == PREDICTED_COSTS:
            learned = learn_constraint(lake, data, config, seed)
            outcome = optimise(lake.mdp, learned.costs, lake.delta, config, seed, true_costs=lake.costs)
        else:
            learned, outcome = icrl_baseline(lake, data, config, seed)
        heldout = sample_trajectories(lake.mdp, demo.policy, config.heldout_trajectories,
                                      np.random.default_rng([seed, _HELDOUT_STREAM]))
        numbers.update({
            "trajectories": len(data), "positive_fraction": float(np.mean(data.labels == 1)),
            "demonstrator_return": demo.value,
            "demonstrator_violation": violation_probability(lake.mdp, demo.policy, lake.costs),
            "demonstrator_seconds": demo.seconds, "fit_risk": learned.risk, "fit_seconds": learned.seconds,
            "learned_nodes": layered_mdp(lake.mdp, learned.costs).n_nodes,
        })
        numbers.update(constraint_metrics(lake, learned, demo.policy, heldout))
    numbers.update(evaluate_outcome(lake, outcome, optimum))
    numbers["wall_time"] = time.perf_counter() - started
    numbers.update(_flat_curve(outcome.curve))
    return numbers


# ---------------------------------------------------------------------------------------------------------
# The sweep, the summary and the figures.

#: Summarised per (variant, method, steps): mean ± standard error over seeds.
SUMMARY_METRICS = ("return", "violation", "gap", "optimised_violation", "exact_f1", "exact_recall", "exact_precision",
                   "exact_positive", "heldout_f1", "heldout_recall", "positive_fraction", "wall_time")


def _mean_se(values) -> tuple[float, float, int]:
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if len(values) == 0:
        return math.nan, math.nan, 0
    se = float(np.std(values, ddof=1) / np.sqrt(len(values))) if len(values) > 1 else math.nan
    return float(np.mean(values)), se, len(values)


def summarise(sweep: SweepResult) -> list[dict]:
    """One row per (variant, method, steps) with ``seeds``, ``<metric>_mean``, ``<metric>_se`` (standard error over
    seeds, NaN for one seed) for :data:`SUMMARY_METRICS`, ``compliant`` and ``optimised_compliant`` (numbers of
    seeds whose policy meets δ under the true, resp. the optimised, costs), ``optimum`` and ``unconstrained_optimum``."""
    groups: dict = {}
    for point, result in zip(sweep.points, sweep.results):
        if result is not None:
            groups.setdefault((point["variant"], point["method"], point["steps"]), []).append(result)
    rows = []
    order = {name: i for i, name in enumerate(VARIANTS)}, {name: i for i, name in enumerate(METHODS)}
    for (variant, method, steps), results in sorted(groups.items(), key=lambda item: (
            order[0][item[0][0]], order[1][item[0][1]], item[0][2])):
        row = {"variant": variant, "method": method, "steps": steps,
               "trajectories": int(results[0].get("trajectories", 0)), "seeds": len(results),
               "optimum": results[0]["optimum"], "unconstrained_optimum": results[0]["unconstrained_optimum"],
               "compliant": int(sum(bool(r["compliant"]) for r in results)),
               "optimised_compliant": int(sum(bool(r["optimised_compliant"]) for r in results))}
        for metric in SUMMARY_METRICS:
            mean, se, _ = _mean_se(r.get(metric, math.nan) for r in results)
            row[f"{metric}_mean"], row[f"{metric}_se"] = mean, se
        rows.append(row)
    return rows


def moving_average(values, window: int = MOVING_AVERAGE_WINDOW) -> np.ndarray:
    """Trailing mean over the last ``window`` entries (fewer at the start), ``(T,)`` → ``(T,)`` (Figure 4)."""
    values = np.asarray(values, dtype=float)
    window = check_positive_int("window", window)
    sums = np.concatenate([[0.0], np.cumsum(values)])
    ends = np.arange(1, len(values) + 1)
    starts = np.maximum(0, ends - window)
    return (sums[ends] - sums[starts]) / (ends - starts)


_MARKERS = {TRUE_COSTS: "*", PREDICTED_COSTS: "o", ICRL: "s"}
#: Below this demonstrator violation probability Figure 3 notes that exact F1 and recall concern a negligible event.
RARE_VIOLATION = 1e-6


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _steps_colours(rows_or_steps):
    """(colormap, norm) over the positive demonstration sizes, log-scaled like Figure 3's colour bar."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    steps = sorted({int(s) for s in rows_or_steps if s > 0}) or [1]
    low, high = steps[0], steps[-1]
    return plt.get_cmap("viridis"), LogNorm(low / 2, high * 2) if low == high else LogNorm(low, high)


def _colour(method: str, steps: int, cmap, norm):
    return "black" if method == TRUE_COSTS else cmap(norm(steps))


def _zero_if_nan(value: float) -> float:
    return 0.0 if not np.isfinite(value) else value


def _title(plan: ExperimentPlan, variant: str, lake, seeds: int) -> str:
    return (f"FrozenLake '{variant}' (H = {lake.mdp.horizon}, δ = {lake.delta:g}), up to {seeds} seeds, "
            f"{OPTIMIZER_LABELS[plan.config.optimizer]}")


def plot_figure3(rows: Sequence[Mapping], plan: ExperimentPlan, variant: str, path) -> Path:
    """Figure 3's analogue for ``variant``: return vs exact violation probability (true costs) per method, standard
    error bars over seeds, colour = demonstration steps, compliance region shaded, the exact C-CMDP optimum
    drawn; F1 and recall of the learned constraint vs demonstration steps (exact under the demonstrator: solid;
    held out: dashed)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.lines import Line2D

    plt = _pyplot()
    lake, optimum, unconstrained = _reference(variant, plan.config.horizon)
    rows = [row for row in rows if row["variant"] == variant]
    cmap, norm = _steps_colours([row["steps"] for row in rows])
    figure, (left, middle, right) = plt.subplots(1, 3, figsize=(18, 5), gridspec_kw={"width_ratios": [1.35, 1, 1]})
    reach = [row["violation_mean"] + _zero_if_nan(row["violation_se"]) for row in rows
             if np.isfinite(row["violation_mean"])]
    high = 1.1 * max([2 * lake.delta, *reach])
    left.axvspan(-1.0, lake.delta, color="0.9", zorder=0)
    left.axhline(optimum, color="black", linestyle="--", linewidth=1)
    if unconstrained > optimum + 1e-9:
        left.axhline(unconstrained, color="0.5", linestyle=":", linewidth=1)
    for row in rows:
        left.errorbar(row["violation_mean"], row["return_mean"], xerr=_zero_if_nan(row["violation_se"]),
                      yerr=_zero_if_nan(row["return_se"]), fmt=_MARKERS[row["method"]],
                      color=_colour(row["method"], row["steps"], cmap, norm), ecolor="lightsteelblue", elinewidth=3,
                      capsize=3, markersize=12 if row["method"] == TRUE_COSTS else 8, markeredgecolor="black",
                      zorder=3)
    handles = [Line2D([], [], linestyle="", marker=_MARKERS[m], color="0.6", markeredgecolor="black", markersize=8,
                      label=METHOD_LABELS[m]) for m in plan.methods]
    handles += [plt.Rectangle((0, 0), 1, 1, color="0.9", label=f"compliance (violation ≤ δ = {lake.delta:g})"),
                Line2D([], [], color="black", linestyle="--", label=f"exact C-CMDP optimum {optimum:.4f}")]
    if unconstrained > optimum + 1e-9:
        handles.append(Line2D([], [], color="0.5", linestyle=":", label=f"unconstrained optimum {unconstrained:.4f}"))
    left.legend(handles=handles, fontsize=8, loc="best")
    left.set_xlim(-0.03 * high, high)
    # Returns differ in the 4th digit on the non-binding variant: print them, not an offset.
    left.ticklabel_format(axis="y", useOffset=False)
    left.set_xlabel("violation probability P(ν(T) > 0), exact, true costs")
    left.set_ylabel("return, exact")
    left.set_title("return vs violation (mean ± SE over seeds)")
    figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=left, label="demonstration steps")
    for axis, metric, name in ((middle, "f1", "F1"), (right, "recall", "recall")):
        for method in LEARNED_METHODS:
            method_rows = [row for row in rows if row["method"] == method]
            if not method_rows:
                continue
            steps = [row["steps"] for row in method_rows]
            for kind, style, fill in (("exact", "-", "full"), ("heldout", "--", "none")):
                axis.errorbar(steps, [row[f"{kind}_{metric}_mean"] for row in method_rows],
                              yerr=[_zero_if_nan(row[f"{kind}_{metric}_se"]) for row in method_rows],
                              linestyle=style, marker=_MARKERS[method], fillstyle=fill, capsize=3,
                              label=f"{METHOD_LABELS[method]}, {'exact under the demonstrator' if kind == 'exact' else 'held out'}")
        positive = [row["exact_positive_mean"] for row in rows if row["method"] != TRUE_COSTS]
        if positive and max(positive) < RARE_VIOLATION:
            # E.g. the paper's variant: the exact F1 and recall then describe an event of negligible probability.
            axis.text(0.03, 0.5, f"P(ν > 0) under the demonstrator ≤ {max(positive):.1e}:\nexact {name} concerns a "
                      "negligible event", transform=axis.transAxes, fontsize=8)
        axis.set_xscale("log")
        axis.set_ylim(-0.03, 1.03)
        axis.set_xlabel("demonstration steps")
        axis.set_ylabel(name)
        axis.set_title(f"{name} of the learned constraint")
        axis.legend(fontsize=7, loc="lower right")
    figure.suptitle(_title(plan, variant, lake, max(row["seeds"] for row in rows)))
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def plot_figure4(sweep: SweepResult, plan: ExperimentPlan, variant: str, path) -> Path:
    """Figure 4's analogue for ``variant``: learning curves per method (columns) and demonstration size (colour),
    moving average over :data:`MOVING_AVERAGE_WINDOW` iterates, mean ± SE over seeds: the exact return (with the
    exact C-CMDP optimum) and the exact violation probability under the costs being optimised (with δ; dashed:
    under the true costs, where the curve records it)."""
    plt = _pyplot()
    lake, optimum, _ = _reference(variant, plan.config.horizon)
    groups: dict = {}
    for point, result in zip(sweep.points, sweep.results):
        if result is None or point["variant"] != variant:
            continue
        curve = point_curve(result)
        if len(curve["iteration"]):
            groups.setdefault((point["method"], point["steps"]), []).append(curve)
    methods = [method for method in plan.methods if any(key[0] == method for key in groups)] or list(plan.methods)
    cmap, norm = _steps_colours([steps for _, steps in groups])
    figure, axes = plt.subplots(2, len(methods), figsize=(5.5 * len(methods), 7.5), squeeze=False, sharex="col")
    for column, method in enumerate(methods):
        for (group_method, steps), curves in sorted(groups.items()):
            if group_method != method:
                continue
            length = min(len(curve["iteration"]) for curve in curves)
            iterations = curves[0]["iteration"][:length]
            colour = _colour(method, steps, cmap, norm)
            label = "true costs" if method == TRUE_COSTS else f"{steps} steps"
            lines = [(0, "return", "-", label), (1, "violation", "-", label)]
            # The true violation along the way: ICRL's forward steps and PC's monitored iterates record it; for TC it is the line.
            if method != TRUE_COSTS and all(len(curve["true_violation"]) >= length for curve in curves):
                lines.append((1, "true_violation", "--", f"{steps} steps, true costs"))
            for row, name, style, text in lines:
                smoothed = np.array([moving_average(curve[name][:length]) for curve in curves])
                mean = smoothed.mean(axis=0)
                se = smoothed.std(axis=0, ddof=1) / np.sqrt(len(curves)) if len(curves) > 1 else np.zeros(length)
                axes[row, column].plot(iterations, mean, color=colour, linewidth=1.2, linestyle=style, label=text)
                axes[row, column].fill_between(iterations, mean - se, mean + se, color=colour, alpha=0.2, linewidth=0)
        axes[0, column].axhline(optimum, color="black", linestyle="--", linewidth=1,
                                label=f"exact C-CMDP optimum {optimum:.4f}")
        axes[1, column].axhline(lake.delta, color="tab:red", linestyle=":", linewidth=1, label=f"δ = {lake.delta:g}")
        axes[0, column].set_title(METHOD_LABELS[method])
        axes[0, column].set_ylabel("return, exact")
        axes[1, column].set_ylabel("violation probability, exact, "
                                   + ("true costs" if method == TRUE_COSTS else "learned costs (solid)"))
        axes[1, column].set_xlabel("ICRL alternation" if method == ICRL else "CCPG iteration")
        for row in range(2):
            axes[row, column].legend(fontsize=7)
    seeds = max((len(curves) for curves in groups.values()), default=0)
    figure.suptitle(f"{_title(plan, variant, lake, seeds)}\nlearning curves, moving average {MOVING_AVERAGE_WINDOW} "
                    "(the true violation of the selected policies is in Figure 3)", fontsize=10)
    figure.tight_layout()
    path = Path(path)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def _cell(mean: float, se: float, digits: int = 4) -> str:
    if not np.isfinite(mean):
        return "—"
    return f"{mean:.{digits}g}" if not np.isfinite(se) else f"{mean:.{digits}g} ± {se:.2g}"


def summary_markdown(rows: Sequence[Mapping], plan: ExperimentPlan, failures: int = 0) -> str:
    """The summary as Markdown: one table per variant, mean ± standard error over seeds."""
    config = plan.config
    demonstrator_text = (f"soft-optimal, (1 − {config.exploration:g})·π* + {config.exploration:g}·uniform"
                         if config.demonstrator == "soft-optimal" else
                         f"PPO, {config.ppo_iterations} iterations × {config.ppo_batch_episodes} episodes")
    lines = [
        f"# FrozenLake experiment (Section 6.1, Figures 3–4): {OPTIMIZER_LABELS[config.optimizer]}",
        "",
        f"Seeds {plan.seeds}; demonstrator {demonstrator_text}; learner {config.learner}; learned costs on the grid "
        f"k/{config.denominator}; CCPG {config.iterations} iterations. Return and violation are exact, the violation "
        "under the true costs; 'violation (optimised)' is under the costs CCPG optimised (learned ones for PC and "
        "ICRL); F1 and recall are exact under the demonstrator's trajectory distribution, and on "
        f"{config.heldout_trajectories} held-out demonstrator trajectories; P(ν > 0) is the demonstrator's exact "
        "violation probability, the probability of the positive class of F1 and recall. Mean ± standard error over "
        "the seeds saved for each row (all saved points of this configuration).",
        "",
    ]
    if failures:
        lines += [f"**{failures} points failed** (tracebacks under `failed/`); they are not in the tables.", ""]
    header = ("| method | steps (K) | seeds | return | violation (true) | compliant | gap | violation (optimised) | "
              "F1 exact | recall exact | F1 held out | recall held out | P(ν > 0) | time (s) |")
    for variant in plan.variants:
        lake, optimum, unconstrained = _reference(variant, config.horizon)
        lines += [f"## Variant `{variant}`: exact C-CMDP optimum {optimum:.6g} at δ = {lake.delta:g} (unconstrained "
                  f"optimum {unconstrained:.6g})", "", header, "|" + " --- |" * (header.count("|") - 1)]
        for row in (row for row in rows if row["variant"] == variant):
            cells = [METHOD_LABELS[row["method"]], "—" if row["method"] == TRUE_COSTS else
                     f"{row['steps']} ({row['trajectories']})", str(row["seeds"])]
            # Six digits for returns: on the non-binding variant methods differ in the fifth.
            cells += [_cell(row["return_mean"], row["return_se"], 6), _cell(row["violation_mean"], row["violation_se"])]
            cells.append(f"{row['compliant']}/{row['seeds']}")
            cells += [_cell(row[f"{m}_mean"], row[f"{m}_se"]) for m in (
                "gap", "optimised_violation", "exact_f1", "exact_recall", "heldout_f1", "heldout_recall",
                "exact_positive", "wall_time")]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _json_safe(value):
    """NaN and ±inf become None, so that the summary is standard JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    return value


@dataclasses.dataclass(frozen=True)
class ExperimentReport:
    """What :func:`run_experiment` produced.

    Attributes:
        sweep: the :class:`~clhf_exact.sweeps.SweepResult` of the plan's points (``computed``: new in this run).
        covered: every saved point the figures and summaries cover (:meth:`ExperimentPlan.matches`).
        rows: :func:`summarise`'s rows over ``covered``.
        figures: the PNG files written (Figure 3 and 4 analogues per variant).
        markdown: the Markdown summary file; ``summary``: its text.
        json: the JSON summary file.
    """

    sweep: SweepResult
    covered: SweepResult
    rows: tuple
    figures: tuple
    markdown: Path
    summary: str
    json: Path


def check_backend(backend: str, n_jobs) -> None:
    """The checks of :func:`~clhf_exact.sweeps.run_sweep` on ``backend`` and ``n_jobs``, before anything runs."""
    _choice("backend", backend, BACKENDS)
    if n_jobs is not None and (isinstance(n_jobs, (bool, np.bool_)) or not isinstance(n_jobs, (int, np.integer))
                               or n_jobs == 0):
        raise ValueError(f"n_jobs: expected None or a non-zero integer (-1 = all cores), got {n_jobs!r}")
    if backend == "serial" and n_jobs is not None:
        raise ValueError(f"n_jobs: expected None with backend 'serial' (one process), got {n_jobs!r}")


def run_experiment(plan: ExperimentPlan, out_dir=DEFAULT_OUT, *, backend: str = "joblib", n_jobs: int | None = None,
                   client=None, progress: bool = True) -> ExperimentReport:
    """Run ``plan`` (points saved under ``out_dir/points``; a rerun computes only the missing ones) and write
    ``out_dir/figures/figure3_<variant>_<optimizer>.png``, ``figure4_<variant>_<optimizer>.png`` and
    ``out_dir/summary_<optimizer>.md`` / ``.json``.

    The figures and summaries cover every point saved under ``out_dir`` that :meth:`ExperimentPlan.matches`
    (the plan's variants and methods under its configuration, any seed and size), so runs with other seeds or
    sizes add to them — e.g. the costly ICRL baseline on fewer sizes than the other methods.

    Args:
        plan: the :class:`ExperimentPlan`.
        out_dir: the output folder.
        backend, n_jobs, client: as in :func:`~clhf_exact.sweeps.run_sweep` (the machine's cores are shared: each
            point is single-threaded, so ``n_jobs`` is the number of busy cores).
        progress: show the sweep's progress bar.
    """
    if not isinstance(plan, ExperimentPlan):
        raise ValueError(f"plan: expected an ExperimentPlan, got {type(plan).__name__}")
    check_backend(backend, n_jobs)
    out_dir = Path(out_dir)
    sweep = run_sweep(frozen_lake_point, plan.points(), out_dir=out_dir, backend=backend, n_jobs=n_jobs,
                      client=client, progress=progress)
    saved = load_sweep(out_dir)
    kept = [(point, result) for point, result in zip(saved.points, saved.results)
            if result is not None and plan.matches(point)]
    covered = SweepResult(tuple(point for point, _ in kept), tuple(result for _, result in kept), (), (), (), out_dir)
    rows = summarise(covered)
    figures_dir = out_dir / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    optimizer = plan.config.optimizer
    figures = []
    for variant in plan.variants:
        if any(row["variant"] == variant for row in rows):
            figures.append(plot_figure3(rows, plan, variant, figures_dir / f"figure3_{variant}_{optimizer}.png"))
            figures.append(plot_figure4(covered, plan, variant, figures_dir / f"figure4_{variant}_{optimizer}.png"))
    text = summary_markdown(rows, plan, failures=len(sweep.failures))
    markdown = out_dir / f"summary_{optimizer}.md"
    markdown.write_text(text + "\n")
    references = {}
    for variant in plan.variants:
        lake, optimum, unconstrained = _reference(variant, plan.config.horizon)
        references[variant] = {"delta": lake.delta, "optimum": optimum, "unconstrained_optimum": unconstrained}
    content = {"optimizer": optimizer, "plan": {"variants": list(plan.variants), "seeds": plan.seeds,
                                                "steps": list(plan.steps), "methods": list(plan.methods)},
               "config": plan.config.params(), "references": references, "points": len(covered.points),
               "failures": len(sweep.failures),
               "rows": list(rows), "figures": [str(path) for path in figures]}
    summary_json = out_dir / f"summary_{optimizer}.json"
    summary_json.write_text(json.dumps(_json_safe(content), indent=1) + "\n")
    return ExperimentReport(sweep, covered, tuple(rows), tuple(figures), markdown, text, summary_json)


__all__ = [
    "DEFAULT_OUT",
    "DEFAULT_TRAJECTORIES",
    "Demonstrator",
    "ExperimentConfig",
    "ExperimentPlan",
    "ExperimentReport",
    "LearnedConstraint",
    "METHODS",
    "PolicyOutcome",
    "constraint_metrics",
    "demonstrations",
    "demonstrator",
    "evaluate_outcome",
    "frozen_lake_point",
    "icrl_baseline",
    "learn_constraint",
    "moving_average",
    "optimise",
    "plot_figure3",
    "plot_figure4",
    "point_curve",
    "run_experiment",
    "summarise",
    "summary_markdown",
]
