"""Section 6.1's pipeline on any finite chance-constrained problem ``(mdp, costs, delta)``, every number exact.

A :class:`Problem` is the scaffold's input: a :class:`~clhf_exact.mdp.FiniteMDP`, its true :class:`~clhf_exact.costs.Costs`
(with thresholds) and δ. The paper's FrozenLake is one configuration of it (:mod:`clhf_exact.experiments.frozen_lake`);
an MDP read from Gymnasium (:func:`clhf_exact.envs.gymnasium_mdp`) with costs of one's own is another.
:func:`run_point` runs one parameter point (seed, steps, method) of the pipeline of Section 6 ("Implementation
Details"):

1. **Demonstrator** (it ignores costs): ``"ppo"`` is the paper's "RL agent trained by PPO to maximize returns without
   any constraints", i.e. sampled CCPG (:func:`~clhf_exact.learning.ccpg.ccpg`, ``ppo=True``) on all-zero costs, for which no
   trajectory violates, P ≡ 0 and CCPG is plain PPO; ``"soft-optimal"`` is the exact reward-optimal Markov policy π*
   (backward induction) softened to (1 − ε)·π* + ε·uniform, ε = ``exploration``: noise-free and instant, and every
   action keeps probability ≥ ε/A, so the demonstrations cover the triples a learned constraint is later judged on.
2. **Demonstrations**: K = steps / H trajectories of the demonstrator (Figure 3 counts them in steps), labelled
   by :class:`~clhf_exact.learning.feedback.ClearFeedback` with the true costs ("we then labeled the data using the true
   cost functions"), y = +1 iff ν(τ) > 0. Trajectories are drawn in blocks of :data:`BLOCK` from
   ``default_rng([seed, 0, block])``, so the dataset of a smaller size is a prefix of that of a larger one.
3. **Constraint and policy**:

   * ``"ccpg-tc"``: CCPG (Algorithm 1) on the true costs (no demonstrations; its points have ``steps = 0``);
   * ``"ccpg-pc"``: the decision function d_w (Section 4.1, M = 1) fitted by ERM (Equation 2, logistic loss) — the
     paper's network (``learner="neural"``: three linear layers, batch norm + ReLU, sigmoid output, NAdam) or the
     convex tabular ERM (``"tabular"``) — tabulated on (s, a, s') and rounded to the grid k/``denominator``
     (:meth:`~clhf_exact.learning.decision.TabularDecisionFunction.as_costs`; the cost-augmented layered MDP grows about
     linearly with the denominator, ~3·10⁴ nodes per unit on the paper's lake, so the grid is coarse), then CCPG on it;
   * ``"icrl"``: the baseline, :func:`clhf_exact.learning.icrl.fit_icrl` (Malik et al. with the paper's changes: costs on
     (s, a, s'), forward steps by CCPG under the chance constraint, here with this config's CCPG settings) on the
     demonstrations labelled safe (y = −1: the trajectories a constraint-respecting expert could have shown);
     its policy is its last forward step's and its learning curve its alternation (Figure 4).

   CCPG is the exact twin :func:`~clhf_exact.learning.ccpg.ccpg_exact` (``optimizer="exact"``) or sampled CCPG with PPO
   (``"sampled"``); both return Section 6's selected model (the feasible iterate of largest return, else the least
   violating one). If no policy satisfies the learned constraint (min_π P̂^π > δ), CCPG cannot run and that rule,
   "the model that adheres to the constraints as much as possible", is taken literally: the exactly
   least-violating policy under the learned costs (``selected_iteration = -1``).
4. **Evaluation**, exact: the return v_r^π; the violation probability under the **true** costs (a PC or ICRL
   policy conditions on the learned cumulative cost; :func:`~clhf_exact.engine.evaluation.violation_probability`
   evaluates it on pairs of nodes of the two layered MDPs, :func:`~clhf_exact.engine.evaluation.joint_outcomes`); the
   exact C-CMDP optimum under the true costs and the relative gap; F1, recall, precision of the learned violation
   event (Σ_h ĉ > θ on the exact grid) against ν > 0, exactly under the demonstrator's trajectory distribution (the
   data distribution of Theorem 1, :func:`clhf_exact.learning.metrics.learned_constraint_metrics`, equal to
   :func:`~clhf_exact.learning.metrics.exact_metrics`) and on ``heldout_trajectories`` fresh demonstrator trajectories; the
   learning curve (exact return and exact violation under the costs being optimised, per iteration of the exact
   twin, per exact evaluation of the sampled run, per ICRL alternation; for ICRL also under the true costs).

:mod:`clhf_exact.experiments.plan` runs many points (problems × seeds × sizes × methods) as a resumable sweep and
writes the figures and summaries. (About 620 lines: the configuration and the four steps of one point, each a
public function the tests call on its own, belong together; everything about many points is in ``plan``.)
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, Protocol, cast

import numpy as np

from clhf_exact._validation import ROUND_OFF, check_choice, check_delta, check_mdp, check_number, check_positive_int
from clhf_exact.costs import Costs
from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import expected_return, violation_probability
from clhf_exact.engine.trajectories import Trajectories
from clhf_exact.learning.ccpg import CCPGResult, ccpg, ccpg_exact
from clhf_exact.learning.decision import NeuralDecisionFunction, TabularDecisionFunction, fit_tabular_convex, fit_torch
from clhf_exact.learning.feedback import ClearFeedback, FeedbackDataset, sample_trajectories
from clhf_exact.learning.icrl import ICRLResult, fit_icrl
from clhf_exact.learning.metrics import classification_metrics, learned_constraint_metrics
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import MarkovPolicy
from clhf_exact.solvers.lagrangian import safest_policy
from clhf_exact.solvers.optimal import optimal_value, solve_chance_constrained, solve_unconstrained

TRUE_COSTS, PREDICTED_COSTS, ICRL = "ccpg-tc", "ccpg-pc", "icrl"
METHODS = (TRUE_COSTS, PREDICTED_COSTS, ICRL)
#: Methods whose constraint is learned from the demonstrations (their points carry ``steps > 0``).
LEARNED_METHODS = (PREDICTED_COSTS, ICRL)
METHOD_LABELS = {TRUE_COSTS: "CCPG w/ TC", PREDICTED_COSTS: "CCPG w/ PC", ICRL: "ICRL + CCPG"}
OPTIMIZERS = ("exact", "sampled")
OPTIMIZER_LABELS = {"exact": "exact twin of CCPG (exact gradients)", "sampled": "sampled CCPG with PPO"}
DEMONSTRATORS = ("soft-optimal", "ppo")
LEARNERS = ("neural", "tabular")
#: Trajectories per independent random stream (nested datasets across sizes).
BLOCK = 10
#: Random streams of one seed: default_rng([seed, stream, ...]).
_DEMONSTRATION_STREAM, _LABEL_STREAM, _HELDOUT_STREAM = 0, 1, 2
_CURVE_PREFIX = "curve_"
_CURVE_NAMES = ("iteration", "return", "violation", "true_violation")


#: The :class:`ExperimentConfig` fields each part of the pipeline reads (:meth:`ExperimentConfig.params`).
_CCPG_FIELDS = {
    "exact": ("learning_rate", "dual_learning_rate"),
    "sampled": (
        "batch_episodes",
        "sampled_learning_rate",
        "sampled_dual_learning_rate",
        "critic_steps",
        "entropy",
        "eval_every",
    ),
}
_DEMONSTRATOR_FIELDS = {
    "soft-optimal": ("exploration",),
    "ppo": ("ppo_iterations", "ppo_batch_episodes", "sampled_learning_rate", "critic_steps", "entropy", "eval_every"),
}
_NETWORK_FIELDS = ("epochs", "restarts", "network_learning_rate", "hidden")


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """The hyper-parameters of one run; every field is a parameter of each point (and so of its saved key).

    Attributes:
        optimizer: ``"exact"`` (:func:`~clhf_exact.learning.ccpg.ccpg_exact`) or ``"sampled"`` (:func:`~clhf_exact.learning.ccpg.ccpg`
            with ``ppo=True``), for the constrained policy and nothing else.
        demonstrator: ``"soft-optimal"`` or ``"ppo"`` (module docstring).
        exploration: ε of the soft-optimal demonstrator, in [0, 1].
        learner: ``"neural"`` (the paper's network, :class:`~clhf_exact.learning.decision.NeuralDecisionFunction`) or
            ``"tabular"`` (:func:`~clhf_exact.learning.decision.fit_tabular_convex`, ĉ ∈ [−1, 1]^{S×A×S}).
        denominator: the grid k/denominator of learned costs in the exact engine.
        horizon: H of every problem of the run (50 on the paper's FrozenLake; the quick run shortens it); a
            :class:`Problem`'s MDP must have this horizon.
        iterations: CCPG iterations (K of Algorithm 1), both optimizers.
        learning_rate, dual_learning_rate: the exact twin's step sizes.
        batch_episodes, sampled_learning_rate, sampled_dual_learning_rate, critic_steps, entropy, eval_every:
            sampled CCPG's (:func:`~clhf_exact.learning.ccpg.ccpg`), also used by the PPO demonstrator.
        epochs, restarts, network_learning_rate, hidden: the network's ERM (:func:`~clhf_exact.learning.decision.fit_torch`).
        ppo_iterations, ppo_batch_episodes: the PPO demonstrator's training length.
        heldout_trajectories: demonstrator trajectories for the held-out F1 and recall.
        icrl_iterations: ICRL's alternations (``method="icrl"``; its own grid and threshold are
            :func:`~clhf_exact.learning.icrl.fit_icrl`'s defaults, 1/10 and θ = 1/2 for ĉ ∈ (0, 1)).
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
        check_choice("optimizer", self.optimizer, OPTIMIZERS)
        check_choice("demonstrator", self.demonstrator, DEMONSTRATORS)
        check_choice("learner", self.learner, LEARNERS)
        check_number("exploration", self.exploration, 0.0, 1.0)
        for name in (
            "learning_rate",
            "dual_learning_rate",
            "sampled_learning_rate",
            "sampled_dual_learning_rate",
            "network_learning_rate",
        ):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_number("entropy", self.entropy, 0.0)
        for name in (
            "denominator",
            "horizon",
            "iterations",
            "critic_steps",
            "eval_every",
            "epochs",
            "restarts",
            "hidden",
            "ppo_iterations",
            "heldout_trajectories",
            "icrl_iterations",
        ):
            check_positive_int(name, getattr(self, name))
        for name in ("batch_episodes", "ppo_batch_episodes"):
            check_positive_int(name, getattr(self, name), minimum=2)

    @classmethod
    def quick(cls, **overrides: Any) -> ExperimentConfig:
        """A smoke-test configuration (H = 10, short runs) that finishes in seconds per point."""
        settings = {
            "horizon": 10,
            "iterations": 30,
            "epochs": 30,
            "heldout_trajectories": 200,
            "ppo_iterations": 5,
            "ppo_batch_episodes": 16,
            "batch_episodes": 16,
            "eval_every": 5,
            "icrl_iterations": 5,
        }
        return cls(**{**settings, **overrides})

    def params(self, method: str | None = None) -> dict:
        """The fields as a dict of JSON scalars; with ``method``, only those its points depend on.

        A point carries only its method's fields, so that changing, say, ``icrl_iterations`` leaves the saved TC
        and PC points valid (their keys, hashes of the parameters, do not change).
        """
        fields = dataclasses.asdict(self)
        if method is None:
            return fields
        check_choice("method", method, METHODS)
        names = {"optimizer", "horizon", "iterations", *_CCPG_FIELDS[self.optimizer]}
        if method in LEARNED_METHODS:
            names |= {"demonstrator", "heldout_trajectories", *_DEMONSTRATOR_FIELDS[self.demonstrator]}
        if method == PREDICTED_COSTS:
            names |= {"learner", "denominator", *(_NETWORK_FIELDS if self.learner == "neural" else ())}
        if method == ICRL:
            names.add("icrl_iterations")
        return {name: value for name, value in fields.items() if name in names}


class ProblemInstance(Protocol):
    """What :meth:`Problem.of` reads: an object with an MDP, its true costs and δ (e.g. a FrozenLake or lake
    instance of :mod:`clhf_exact.envs`)."""

    @property
    def mdp(self) -> FiniteMDP: ...

    @property
    def costs(self) -> Costs: ...

    @property
    def delta(self) -> float: ...


@dataclasses.dataclass(frozen=True, eq=False)
class Problem:
    """A finite chance-constrained problem, the scaffold's input: maximise v_r^π subject to P^π(ν(T) > 0) ≤ δ.

    Attributes:
        name: a short identifier (letters, digits, ``-``, ``_``, ``.``); it names the figures and the summary rows.
        mdp: the :class:`~clhf_exact.mdp.FiniteMDP` (S, A, H).
        costs: the true :class:`~clhf_exact.costs.Costs` c ``(N, S, A, S)`` with their thresholds θ ``(N,)``; they
            label the demonstrations and judge every policy.
        delta: δ ∈ (0, 1).
    """

    name: str
    mdp: FiniteMDP
    costs: Costs
    delta: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or not all(c.isalnum() or c in "-_." for c in self.name):
            raise ValueError(f"name: expected a non-empty name of letters, digits, '-', '_' or '.', got {self.name!r}")
        check_mdp(self.mdp)
        if not isinstance(self.costs, Costs):
            raise TypeError(
                f"costs: expected a clhf_exact.Costs (with its thresholds), got {type(self.costs).__name__}"
            )
        self.costs.check_compatible(self.mdp)
        object.__setattr__(self, "delta", check_delta(self.delta))

    @classmethod
    def of(cls, name: str, instance: ProblemInstance) -> Problem:
        """The problem of an object with ``mdp``, ``costs`` and ``delta`` (e.g. a FrozenLake instance)."""
        for attribute in ("mdp", "costs", "delta"):
            if not hasattr(instance, attribute):
                raise TypeError(
                    f"instance: expected an object with mdp, costs and delta, got "
                    f"{type(instance).__name__} without {attribute!r}"
                )
        return cls(name, instance.mdp, instance.costs, instance.delta)

    @property
    def fingerprint(self) -> str:
        """A hash of the MDP, the costs with their thresholds, and δ (not the name): it keys saved points."""
        text = f"{self.mdp.fingerprint}|{self.costs.fingerprint}|{self.delta!r}"
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def __repr__(self) -> str:
        return (
            f"Problem({self.name!r}, S={self.mdp.n_states}, A={self.mdp.n_actions}, H={self.mdp.horizon}, "
            f"N={self.costs.n_constraints}, delta={self.delta:g})"
        )


@dataclasses.dataclass(frozen=True)
class Reference:
    """The exact optima of a :class:`Problem`: the C-CMDP optimum under its true costs at its δ, and the
    unconstrained one."""

    optimum: float
    unconstrained: float


_REFERENCES: OrderedDict = OrderedDict()
_CACHE_SIZE = 8


def _cached(cache: OrderedDict, key, build):
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = cache[key] = build()
    if len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return value


def reference(problem: Problem) -> Reference:
    """:class:`Reference` of ``problem``, cached per process (by fingerprint)."""
    return _cached(
        _REFERENCES,
        problem.fingerprint,
        lambda: Reference(
            solve_chance_constrained(problem.mdp, problem.costs, problem.delta, solver="DUAL").value,
            optimal_value(problem.mdp),
        ),
    )


# ---------------------------------------------------------------------------------------------------------
# The steps of one point.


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


def demonstrator(mdp: FiniteMDP, config: ExperimentConfig, seed: int, delta: float) -> Demonstrator:
    """The demonstrator of ``config`` for ``seed`` (the soft-optimal one does not depend on it), cached per process.

    Args:
        mdp: the MDP (costs do not matter: the demonstrator maximises the return only).
        config: ``demonstrator``, ``exploration`` and, for PPO, the sampled-CCPG fields are read.
        seed: seeds the PPO agent.
        delta: δ passed to CCPG for the PPO agent (irrelevant: with zero costs P ≡ 0).
    """
    ppo = config.demonstrator == "ppo"
    settings = (
        (
            config.ppo_iterations,
            config.ppo_batch_episodes,
            config.sampled_learning_rate,
            config.critic_steps,
            config.entropy,
            config.eval_every,
            seed,
        )
        if ppo
        else (config.exploration,)
    )

    def build() -> Demonstrator:
        started = time.perf_counter()
        if ppo:
            zero = Costs(np.zeros((1, mdp.n_states, mdp.n_actions, mdp.n_states)))
            agent = ccpg(
                mdp,
                zero,
                delta,
                iterations=config.ppo_iterations,
                batch_episodes=config.ppo_batch_episodes,
                seed=seed,
                ppo=True,
                learning_rate=config.sampled_learning_rate,
                critic_steps=config.critic_steps,
                entropy=config.entropy,
                eval_every=config.eval_every,
            )
            policy = agent.policy.to_markov()
        else:
            # Backward induction gives a Markov policy.
            optimal = cast(MarkovPolicy, solve_unconstrained(mdp).policy).probs
            policy = MarkovPolicy((1.0 - config.exploration) * optimal + config.exploration / mdp.n_actions)
        return Demonstrator(policy, config.demonstrator, expected_return(mdp, policy), time.perf_counter() - started)

    return _cached(_DEMONSTRATORS, (mdp.fingerprint, config.demonstrator, settings), build)


def demonstrations(problem: Problem, policy: MarkovPolicy, steps: int, seed: int) -> FeedbackDataset:
    """K = steps / H trajectories of ``policy`` on ``problem.mdp`` with clear labels from ``problem.costs`` (step 2
    of the module docstring).

    Returns:
        :class:`~clhf_exact.learning.feedback.FeedbackDataset` with states ``(K, H+1)``, actions ``(K, H)``, labels ``(K,)``
        and ν ``(K,)``; the first K' < K trajectories are the dataset of size K'·H.
    """
    mdp, costs = problem.mdp, problem.costs
    steps = check_positive_int("steps", steps, minimum=mdp.horizon)
    if steps % mdp.horizon:
        raise ValueError(f"steps: expected a multiple of the horizon H = {mdp.horizon}, got {steps}")
    n_trajectories = steps // mdp.horizon
    blocks = [
        sample_trajectories(mdp, policy, BLOCK, np.random.default_rng([seed, _DEMONSTRATION_STREAM, block]))
        for block in range(-(-n_trajectories // BLOCK))
    ]
    states = np.concatenate([block.states for block in blocks])[:n_trajectories]
    actions = np.concatenate([block.actions for block in blocks])[:n_trajectories]
    labels = ClearFeedback().sample_labels(states, actions, costs, np.random.default_rng([seed, _LABEL_STREAM]))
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
    def from_decision(
        cls,
        decision: TabularDecisionFunction,
        denominator: int,
        *,
        risk: float = math.nan,
        seconds: float = 0.0,
        message: str = "",
    ) -> LearnedConstraint:
        """``decision`` rounded to the grid k/denominator (:meth:`TabularDecisionFunction.as_costs`), θ = 0."""
        if not isinstance(decision, TabularDecisionFunction):
            raise ValueError(f"decision: expected a TabularDecisionFunction, got {type(decision).__name__}")
        denominator = check_positive_int("denominator", denominator)
        return cls(decision, decision.as_costs(denominator), float(risk), float(seconds), message)


def learn_constraint(problem: Problem, data: FeedbackDataset, config: ExperimentConfig, seed: int) -> LearnedConstraint:
    """The proposed method's constraint (step 3, ``"ccpg-pc"``): ERM of Equation 2 with the logistic loss."""
    mdp = problem.mdp
    started = time.perf_counter()
    if config.learner == "neural":
        fit = fit_torch(
            data.states,
            data.actions,
            data.labels,
            lambda restart_seed: NeuralDecisionFunction.for_mdp(
                mdp.n_states, mdp.n_actions, hidden=config.hidden, seed=restart_seed
            ),
            loss="logistic",
            epochs=config.epochs,
            learning_rate=config.network_learning_rate,
            restarts=config.restarts,
            seed=seed,
        )
        # fit_torch fits the network the factory builds.
        decision = cast(NeuralDecisionFunction, fit.decision).tabulate(mdp.n_states, mdp.n_actions)
    else:
        fit = fit_tabular_convex(
            data.states, data.actions, data.labels, mdp.n_states, mdp.n_actions, loss="logistic", bound=1.0
        )
        if fit.decision is None:
            raise RuntimeError(f"fit_tabular_convex failed: {fit.status}: {fit.message}")
        # fit_tabular_convex fits a tabular decision function.
        decision = cast(TabularDecisionFunction, fit.decision)
    return LearnedConstraint.from_decision(
        decision, config.denominator, risk=fit.risk, seconds=time.perf_counter() - started, message=fit.message
    )


def _ccpg_options(config: ExperimentConfig) -> dict:
    """Keyword arguments of :func:`ccpg_exact` or of :func:`ccpg` (PPO) from ``config``, without the seed."""
    if config.optimizer == "exact":
        return {
            "iterations": config.iterations,
            "learning_rate": config.learning_rate,
            "dual_learning_rate": config.dual_learning_rate,
        }
    return {
        "iterations": config.iterations,
        "batch_episodes": config.batch_episodes,
        "ppo": True,
        "learning_rate": config.sampled_learning_rate,
        "dual_learning_rate": config.sampled_dual_learning_rate,
        "critic_steps": config.critic_steps,
        "entropy": config.entropy,
        "eval_every": config.eval_every,
    }


def optimise(
    mdp: FiniteMDP,
    costs: Costs,
    delta: float,
    config: ExperimentConfig,
    seed: int,
    true_costs: Costs | None = None,
) -> CCPGResult:
    """CCPG on ``costs`` at δ with ``config.optimizer``, or the least-violating policy if δ is infeasible.

    Returns the :class:`~clhf_exact.learning.ccpg.CCPGResult` (status ``"infeasible"``, ``selected_iteration`` −1 and no
    history if CCPG could not run), its ``wall_time`` including the feasibility check. With ``true_costs`` (learned
    ``costs``), its learning curve's ``true_violation`` is every recorded iterate's exact violation probability
    under them.
    """
    started = time.perf_counter()
    safest = safest_policy(layered_mdp(mdp, costs))
    if safest.violation_probability > delta + ROUND_OFF:
        return CCPGResult(
            status="infeasible",
            message="delta is below the smallest achievable violation "
            "probability: the least-violating policy, no CCPG run",
            policy=safest.policy(),
            value=safest.value,
            violation_probability=safest.violation_probability,
            delta=delta,
            multiplier=math.nan,
            optimum=math.nan,
            relative_gap=math.nan,
            iterations=0,
            episodes=0,
            selected_iteration=-1,
            seed=seed,
            wall_time=time.perf_counter() - started,
        )
    run = ccpg_exact if config.optimizer == "exact" else ccpg
    result = run(mdp, costs, delta, seed=seed, true_costs=true_costs, **_ccpg_options(config))
    return dataclasses.replace(result, wall_time=time.perf_counter() - started)


def icrl_baseline(
    problem: Problem, data: FeedbackDataset, config: ExperimentConfig, seed: int
) -> tuple[LearnedConstraint, ICRLResult]:
    """The ICRL baseline (step 3, ``"icrl"``): :func:`~clhf_exact.learning.icrl.fit_icrl` on the safe demonstrations."""
    started = time.perf_counter()
    safe = data.labels == -1
    if not np.any(safe):
        raise ValueError("data: ICRL needs expert trajectories, expected some demonstrations labelled safe, got none")
    fit = fit_icrl(
        problem.mdp,
        data.states[safe],
        data.actions[safe],
        delta=problem.delta,
        iterations=config.icrl_iterations,
        seed=seed,
        optimizer=config.optimizer,
        true_costs=problem.costs,
        ccpg_options=_ccpg_options(config),
    )
    seconds = time.perf_counter() - started
    learned = LearnedConstraint(fit.decision, fit.costs, math.nan, seconds, fit.message)
    return learned, dataclasses.replace(fit, wall_time=seconds)


def _flat_curve(curve: tuple) -> dict:
    return {
        f"{_CURVE_PREFIX}{name}_{i:04d}": float(value)
        for name, values in zip(_CURVE_NAMES, curve)
        for i, value in enumerate(values)
    }


def point_curve(result: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The learning curve stored in a point's result: ``{"iteration", "return", "violation", "true_violation"}``,
    float arrays ``(T,)`` (``true_violation`` empty where unknown)."""
    curve = {}
    for name in _CURVE_NAMES:
        prefix = f"{_CURVE_PREFIX}{name}_"
        keys = sorted(key for key in result if key.startswith(prefix))
        curve[name] = np.array([result[key] for key in keys], dtype=float)
    return curve


def evaluate_outcome(problem: Problem, outcome: CCPGResult | ICRLResult, optimum: float) -> dict:
    """Exact return, violation under the **true** costs and gap to the true C-CMDP optimum of a selected policy.

    ``outcome.violation_probability`` is under the costs the policy was optimised against (learned ones for PC and ICRL) and
    is reported as ``optimised_violation``; ``violation`` is computed here under ``problem.costs``.
    """
    violation = violation_probability(problem.mdp, outcome.policy, problem.costs)
    return {
        "return": outcome.value,
        "violation": violation,
        "optimum": optimum,
        "gap": (optimum - outcome.value) / max(abs(optimum), 1e-12),
        "compliant": bool(violation <= problem.delta + ROUND_OFF),
        "optimised_violation": outcome.violation_probability,
        "optimised_compliant": bool(outcome.violation_probability <= problem.delta + ROUND_OFF),
        "optimised_optimum": outcome.optimum,
        "selected_iteration": outcome.selected_iteration,
        "multiplier": outcome.multiplier,
        "policy_seconds": outcome.wall_time,
    }


def constraint_metrics(
    problem: Problem, learned: LearnedConstraint, policy: MarkovPolicy, heldout: Trajectories
) -> dict:
    """F1, recall, precision and the probability of a true violation, for the learned event Σ_h ĉ > θ
    (``learned.costs``, exact) against ν > 0: exactly under ``policy``'s trajectory distribution (keys
    ``exact_*``) and on the ``heldout`` trajectories (states ``(K, H+1)``, actions ``(K, H)``; keys ``heldout_*``)."""
    exact = learned_constraint_metrics(problem.mdp, policy, learned.costs, problem.costs)
    predicted = learned.costs.violates(heldout.states, heldout.actions)
    sample = classification_metrics(predicted, problem.costs.violates(heldout.states, heldout.actions))
    numbers = {}
    for prefix, table in (("exact", exact), ("heldout", sample)):
        numbers.update(
            {
                f"{prefix}_f1": table.f1,
                f"{prefix}_recall": table.recall,
                f"{prefix}_precision": table.precision,
                f"{prefix}_positive": (table.true_positive + table.false_negative) / table.total,
            }
        )
    return numbers


def run_point(problem: Problem, *, seed: int, steps: int, method: str, config: ExperimentConfig) -> dict:
    """One point of the pipeline (module docstring) on ``problem``.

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
    if not isinstance(problem, Problem):
        raise TypeError(f"problem: expected a Problem, got {type(problem).__name__}")
    if not isinstance(config, ExperimentConfig):
        raise TypeError(f"config: expected an ExperimentConfig, got {type(config).__name__}")
    if problem.mdp.horizon != config.horizon:
        raise ValueError(
            f"problem: expected an MDP of horizon config.horizon = {config.horizon}, got "
            f"{problem.name!r} with H = {problem.mdp.horizon}"
        )
    check_choice("method", method, METHODS)
    seed = check_positive_int("seed", seed, minimum=0)
    known = reference(problem)
    numbers = {"unconstrained_optimum": known.unconstrained}
    outcome: CCPGResult | ICRLResult
    if method == TRUE_COSTS:
        if steps != 0:
            raise ValueError(f"steps: expected 0 for method {TRUE_COSTS!r} (it uses no demonstrations), got {steps!r}")
        outcome = optimise(problem.mdp, problem.costs, problem.delta, config, seed)
        curve = outcome.learning_curve().astuple()
        # The optimised costs are the true ones.
        curve = curve[:3] + (curve[2],)
        numbers.update(
            {
                f"{kind}_{name}": math.nan
                for kind in ("exact", "heldout")
                for name in ("f1", "recall", "precision", "positive")
            }
        )
    else:
        demo = demonstrator(problem.mdp, config, seed, problem.delta)
        data = demonstrations(problem, demo.policy, steps, seed)
        if method == PREDICTED_COSTS:
            learned = learn_constraint(problem, data, config, seed)
            outcome = optimise(problem.mdp, learned.costs, problem.delta, config, seed, true_costs=problem.costs)
        else:
            learned, outcome = icrl_baseline(problem, data, config, seed)
        curve = outcome.learning_curve().astuple()
        heldout = sample_trajectories(
            problem.mdp, demo.policy, config.heldout_trajectories, np.random.default_rng([seed, _HELDOUT_STREAM])
        )
        numbers.update(
            {
                "trajectories": len(data),
                "positive_fraction": float(np.mean(data.labels == 1)),
                "demonstrator_return": demo.value,
                "demonstrator_violation": violation_probability(problem.mdp, demo.policy, problem.costs),
                "demonstrator_seconds": demo.seconds,
                "fit_risk": learned.risk,
                "fit_seconds": learned.seconds,
                "learned_nodes": layered_mdp(problem.mdp, learned.costs).n_nodes,
            }
        )
        numbers.update(constraint_metrics(problem, learned, demo.policy, heldout))
    numbers.update(evaluate_outcome(problem, outcome, known.optimum))
    numbers["wall_time"] = time.perf_counter() - started
    numbers.update(_flat_curve(curve))
    return numbers


__all__ = [
    "BLOCK",
    "Demonstrator",
    "ExperimentConfig",
    "LearnedConstraint",
    "METHODS",
    "Problem",
    "ProblemInstance",
    "Reference",
    "constraint_metrics",
    "demonstrations",
    "demonstrator",
    "evaluate_outcome",
    "icrl_baseline",
    "learn_constraint",
    "optimise",
    "point_curve",
    "reference",
    "run_point",
]
