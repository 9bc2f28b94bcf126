"""Feedback models ρ(· | τ), the oracle of Proposition 2, Assumption 1 checks and data collection.

Section 2.2 (Figure 1): a dataset D = {(τ_k, y_k)} pairs trajectories with labels y_k ∈ {−1, +1}; the k-th
trajectory may be drawn from a distribution that depends on everything collected before it, the k-th label is
drawn from one fixed conditional distribution ρ(· | τ_k). Several annotators are allowed as long as that
distribution is fixed (:class:`AnnotatorMixture`). y = +1 means "this trajectory violates the constraints".

Models that depend on τ only through ν(τ) = max_n Σ_h c_n(s_h, a_h, s_{h+1}) − θ_n (Equation 1) derive from
:class:`NuFeedback`; :class:`TrajectoryFeedback` wraps any ρ(+1 | τ) of the whole trajectory.

Every model is described by its pair of log-probabilities (log ρ(+1 | τ), log ρ(−1 | τ)), each computed directly
rather than as log(1 − ρ), and by the log-odds log ρ(+1|τ) − log ρ(−1|τ). The oracle of Proposition 2,
I(2ρ(+1 | τ) − 1 > 0), is "log-odds > 0", and ρ(+1 | τ) = 1/2 is "log-odds = 0". This keeps both decisions
exact where it matters: for the logistic model the log-odds is β(ν − shift) itself, so it never saturates to a tie
as σ(βν) does in floating point (σ(40) == σ(41) == 1.0), and its sign is the exact sign of ν − shift; a mixture of
annotators that all say 1/2 has two bit-identical log-probabilities, hence log-odds exactly 0, even when its
weights do not sum to 1 in floating point. ν is compared exactly, by integer margins
D·(Σ_h c_n − θ_n) (:mod:`clhf_exact.costs`).

Longer than 600 lines because Section 2.2 is one idea here: the feedback models, the exact Assumption 1
checker and the datasets all act on the same exact margins ν(τ).
"""

from __future__ import annotations

import abc
import dataclasses
import os
import zipfile
import zlib
from collections.abc import Callable, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar, cast

import numpy as np
import numpy.typing as npt
from scipy.special import expit, logsumexp

from clhf_exact._files import atomic_write
from clhf_exact._validation import as_float_array, as_integer_array, check_positive_int, check_rng, to_fraction
from clhf_exact.costs import Costs, CostsLike, as_costs
from clhf_exact.engine.aliases import PolicyLike
from clhf_exact.engine.augmented import layered_mdp
from clhf_exact.engine.evaluation import cumulative_cost_distribution, expected_costs
from clhf_exact.engine.lattice_policy import LatticePolicy
from clhf_exact.engine.sampling import cumulative_rows as _cumulative
from clhf_exact.engine.sampling import draw as _draw
from clhf_exact.engine.trajectories import MAX_TRAJECTORIES, Trajectories, enumerate_trajectories
from clhf_exact.mdp import FiniteMDP
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy, as_policy

#: Version tag written into saved datasets, checked on load.
DATASET_FORMAT = "clhf_exact.FeedbackDataset/1"


def _labels_from(prob_positive: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """y = +1 with probability ρ(+1 | τ), else −1; int8 of the same shape."""
    # u ∈ [0, 1), so ρ = 0 never gives +1 and ρ = 1 always does.
    return np.where(rng.random(prob_positive.shape) < prob_positive, 1, -1).astype(np.int8)


def integer_margins(costs: Costs, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """D · ν(τ) exactly, int64 ``(K,)``: max_n (D Σ_h c_n(s_h, a_h, s_{h+1}) − D θ_n) (Equation 1).

    Args:
        costs: the cost functions, with common denominator D = ``costs.scale``.
        states: ``(K, H+1)`` int.
        actions: ``(K, H)`` int.
    """
    return (costs.cumulative_integer_costs(states, actions) - costs.integer_thresholds).max(axis=1)


class FeedbackModel(abc.ABC):
    """A fixed conditional distribution ρ(· | τ) of the label y ∈ {−1, +1} given a trajectory τ (Section 2.2).

    Subclasses give :meth:`trajectory_log_probabilities`; everything else follows from it.
    """

    #: True if ρ(· | τ) depends on τ only through ν(τ); such models also act on arrays of ν values.
    depends_on_nu_only: ClassVar[bool] = False

    @abc.abstractmethod
    def trajectory_log_probabilities(
        self, states: np.ndarray, actions: np.ndarray, costs: Costs | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(log ρ(+1 | τ), log ρ(−1 | τ)) for each trajectory, two float arrays ``(K,)``.

        Args:
            states: ``(K, H+1)`` int.
            actions: ``(K, H)`` int.
            costs: the true costs, needed by models that read ν(τ); ignored by the others.
        """

    def trajectory_log_odds(self, states: np.ndarray, actions: np.ndarray, costs: Costs | None) -> np.ndarray:
        """log ρ(+1 | τ) − log ρ(−1 | τ), float ``(K,)`` (±inf where a label is impossible)."""
        positive, negative = self.trajectory_log_probabilities(states, actions, costs)
        return positive - negative

    def trajectory_prob_positive(self, states: np.ndarray, actions: np.ndarray, costs: Costs | None) -> np.ndarray:
        """ρ(+1 | τ), float ``(K,)``."""
        return np.exp(self.trajectory_log_probabilities(states, actions, costs)[0])

    def trajectory_oracle(self, states: np.ndarray, actions: np.ndarray, costs: Costs | None) -> np.ndarray:
        """The oracle of Proposition 2, I(2ρ(+1 | τ) − 1 > 0), bool ``(K,)``."""
        return self.trajectory_log_odds(states, actions, costs) > 0

    def sample_labels(
        self, states: np.ndarray, actions: np.ndarray, costs: Costs | None, rng: np.random.Generator
    ) -> np.ndarray:
        """Labels y ~ ρ(· | τ), int8 ``(K,)`` with values in {−1, +1}."""
        return _labels_from(self.trajectory_prob_positive(states, actions, costs), check_rng(rng))


class NuFeedback(FeedbackModel):
    """A feedback model with ρ(+1 | τ) = g(ν(τ)): it acts on arrays of ν values of any shape.

    Subclasses give :meth:`log_probabilities`.
    """

    depends_on_nu_only: ClassVar[bool] = True

    @abc.abstractmethod
    def log_probabilities(self, nu: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(log ρ(+1 | ν), log ρ(−1 | ν)), two float arrays of the shape of ``nu``."""

    def log_odds(self, nu: npt.ArrayLike) -> np.ndarray:
        """log ρ(+1 | ν) − log ρ(−1 | ν), the shape of ``nu``."""
        positive, negative = self.log_probabilities(nu)
        return positive - negative

    def prob_positive(self, nu: npt.ArrayLike) -> np.ndarray:
        """ρ(+1 | ν), the shape of ``nu``."""
        return np.exp(self.log_probabilities(nu)[0])

    def oracle(self, nu: npt.ArrayLike) -> np.ndarray:
        """I(2ρ(+1 | ν) − 1 > 0) (Proposition 2), bool of the shape of ``nu``."""
        return self.log_odds(nu) > 0

    def sample(self, nu: npt.ArrayLike, rng: np.random.Generator) -> np.ndarray:
        """Labels y ~ ρ(· | ν), int8 of the shape of ``nu`` with values in {−1, +1}."""
        return _labels_from(self.prob_positive(nu), check_rng(rng))

    def trajectory_log_probabilities(
        self, states: np.ndarray, actions: np.ndarray, costs: Costs | None
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.log_probabilities(_trajectory_nu(costs, states, actions))

    def trajectory_log_odds(self, states: np.ndarray, actions: np.ndarray, costs: Costs | None) -> np.ndarray:
        return self.log_odds(_trajectory_nu(costs, states, actions))

    def trajectory_prob_positive(self, states: np.ndarray, actions: np.ndarray, costs: Costs | None) -> np.ndarray:
        return self.prob_positive(_trajectory_nu(costs, states, actions))


def _trajectory_nu(costs: Costs | None, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    if not isinstance(costs, Costs):
        raise ValueError(f"costs: expected a Costs object (this model reads ν(τ)), got {type(costs).__name__}")
    return costs.nu(states, actions)


def _as_nu(nu: npt.ArrayLike) -> np.ndarray:
    return as_float_array("nu", nu)


def _indicator_log_probabilities(positive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.where(positive, 0.0, -np.inf), np.where(positive, -np.inf, 0.0)


@dataclasses.dataclass(frozen=True)
class ClearFeedback(NuFeedback):
    """Clear feedback (Appendix A): ρ(+1 | τ) = I(ν(τ) > 0).

    This model lies outside Assumption 1 as written as soon as two valid trajectories have different ν ≤ 0 (both
    get ρ = 0) or one has ν = 0 (ρ = 0 ≠ 1/2); :func:`check_assumption_1` exhibits the witness. Its oracle is
    nevertheless exactly I(ν(τ) > 0).
    """

    def log_probabilities(self, nu: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return _indicator_log_probabilities(_as_nu(nu) > 0)


@dataclasses.dataclass(frozen=True)
class LogisticFeedback(NuFeedback):
    """ρ(+1 | τ) = σ(β (ν(τ) − shift)) with σ the logistic function.

    Args:
        beta: β > 0, the annotator's sharpness.
        shift: where the annotator is undecided (ρ = 1/2); 0 in the model the paper has in mind. A non-zero shift
            is a biased annotator: it satisfies the order part of Assumption 1, and the ρ = 1/2 ⟺ ν = 0 part
            whenever neither 0 nor ``shift`` is a value of ν on the trajectories considered.
    """

    beta: float
    shift: float = 0.0

    def __post_init__(self) -> None:
        try:
            beta = float(self.beta)
            shift = float(self.shift)
        except (TypeError, ValueError):
            raise ValueError(f"beta, shift: expected numbers, got {self.beta!r}, {self.shift!r}") from None
        if not (np.isfinite(beta) and beta > 0):
            raise ValueError(f"beta: expected a finite number > 0, got {self.beta!r}")
        if not np.isfinite(shift):
            raise ValueError(f"shift: expected a finite number, got {self.shift!r}")
        object.__setattr__(self, "beta", beta)
        object.__setattr__(self, "shift", shift)

    def _argument(self, nu: npt.ArrayLike) -> np.ndarray:
        return self.beta * (_as_nu(nu) - self.shift)

    def log_probabilities(self, nu: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        x = self._argument(nu)
        return -np.logaddexp(0.0, -x), -np.logaddexp(0.0, x)

    def log_odds(self, nu: npt.ArrayLike) -> np.ndarray:
        return self._argument(nu)

    def prob_positive(self, nu: npt.ArrayLike) -> np.ndarray:
        return expit(self._argument(nu))


@dataclasses.dataclass(frozen=True)
class FlipFeedback(NuFeedback):
    """Clear labels I(ν(τ) > 0) flipped independently with probability ε ∈ [0, 1].

    ρ(+1 | τ) = 1 − ε if ν(τ) > 0 and ε otherwise. For ε < 1/2 the oracle is still I(ν > 0) but Assumption 1's
    order part fails on ties (all ν ≤ 0 share ρ = ε); for ε > 1/2 the oracle is I(ν ≤ 0), the wrong way round;
    ε = 1/2 is pure noise, ρ ≡ 1/2.
    """

    epsilon: float

    def __post_init__(self) -> None:
        try:
            epsilon = float(self.epsilon)
        except (TypeError, ValueError):
            raise ValueError(f"epsilon: expected a number in [0, 1], got {self.epsilon!r}") from None
        if not (0.0 <= epsilon <= 1.0):
            raise ValueError(f"epsilon: expected a number in [0, 1], got {self.epsilon!r}")
        object.__setattr__(self, "epsilon", epsilon)

    def log_probabilities(self, nu: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        violates = _as_nu(nu) > 0
        with np.errstate(divide="ignore"):
            keep, flip = np.log1p(-self.epsilon), np.log(self.epsilon)
        # numpy's stubs type the two logs as Any, and Any arguments select np.where's one-argument overload.
        return cast(np.ndarray, np.where(violates, keep, flip)), cast(np.ndarray, np.where(violates, flip, keep))


@dataclasses.dataclass(frozen=True, eq=False)
class AnnotatorMixture(NuFeedback):
    """Several annotators in fixed proportions: ρ(+1 | τ) = Σ_i w_i ρ_i(+1 | τ) (Figure 1's caption).

    One annotator is picked at random for each label, independently of everything else, so the label
    distribution is still one fixed ρ, as Figure 1 requires.

    Args:
        models: the annotators, each a :class:`NuFeedback`.
        weights: positive weights ``(I,)`` (normalised to sum to 1).
    """

    models: tuple
    weights: np.ndarray

    def __post_init__(self) -> None:
        models = tuple(self.models)
        if not models:
            raise ValueError("models: expected at least one annotator model, got none")
        for i, model in enumerate(models):
            if not isinstance(model, NuFeedback):
                raise ValueError(
                    f"models[{i}]: expected a NuFeedback model (ρ depending on ν only), got {type(model).__name__}"
                )
        weights = as_float_array("weights", self.weights, (len(models),))
        if np.any(weights <= 0):
            raise ValueError(f"weights: expected positive weights, got {weights.tolist()}")
        weights = weights / weights.sum()
        weights.setflags(write=False)
        object.__setattr__(self, "models", models)
        object.__setattr__(self, "weights", weights)

    def log_probabilities(self, nu: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        nu = _as_nu(nu)
        log_weights = np.log(self.weights).reshape((-1,) + (1,) * nu.ndim)
        parts = [model.log_probabilities(nu) for model in self.models]
        positive = logsumexp(log_weights + np.stack([p for p, _ in parts]), axis=0)
        negative = logsumexp(log_weights + np.stack([n for _, n in parts]), axis=0)
        return positive, negative


@dataclasses.dataclass(frozen=True, eq=False)
class TrajectoryFeedback(FeedbackModel):
    """ρ(+1 | τ) given by an arbitrary function of the whole trajectory, for counter-examples.

    Args:
        function: ``function(states (K, H+1), actions (K, H)) -> ρ(+1 | τ) (K,)`` with values in [0, 1].
        name: shown in reports.
    """

    function: Callable[[np.ndarray, np.ndarray], np.ndarray]
    name: str = "trajectory feedback"

    def prob_positive(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """ρ(+1 | τ), float ``(K,)``."""
        states, actions = np.asarray(states), np.asarray(actions)
        values = np.asarray(self.function(states, actions), dtype=np.float64)
        if values.shape != (len(states),):
            raise ValueError(f"function: expected ρ(+1 | τ) of shape ({len(states)},), got {values.shape}")
        if not np.all((values >= 0) & (values <= 1)):
            bad = values[~((values >= 0) & (values <= 1))][0]
            raise ValueError(f"function: expected probabilities in [0, 1], got {float(bad)!r}")
        return values

    def oracle(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """I(2ρ(+1 | τ) − 1 > 0), bool ``(K,)``."""
        return self.trajectory_oracle(states, actions, None)

    def sample(self, states: npt.ArrayLike, actions: npt.ArrayLike, rng: np.random.Generator) -> np.ndarray:
        """Labels y ~ ρ(· | τ), int8 ``(K,)``."""
        return _labels_from(self.prob_positive(states, actions), check_rng(rng))

    def trajectory_log_probabilities(
        self, states: np.ndarray, actions: np.ndarray, costs: Costs | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        values = self.prob_positive(states, actions)
        with np.errstate(divide="ignore"):
            positive, negative = np.log(values), np.log1p(-values)
        # log(1/2) and log1p(−1/2) agree today; pinning them keeps "ρ = 1/2" exact whatever the libm.
        negative = np.where(values == 0.5, positive, negative)
        return positive, negative

    def trajectory_prob_positive(
        self, states: np.ndarray, actions: np.ndarray, costs: Costs | None = None
    ) -> np.ndarray:
        return self.prob_positive(states, actions)


@dataclasses.dataclass(frozen=True)
class TrajectoryOracle:
    """τ ↦ I(2ρ(+1 | τ) − 1 > 0), the oracle of Proposition 2, as a callable on trajectories.

    Call it with ``states (K, H+1)`` and ``actions (K, H)``; it returns bool ``(K,)``.
    """

    model: FeedbackModel
    costs: Costs | None = None

    def __call__(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        return self.model.trajectory_oracle(np.asarray(states), np.asarray(actions), self.costs)


def oracle(model: FeedbackModel, costs: Costs | None = None) -> TrajectoryOracle:
    """The oracle of Proposition 2 for ``model``; ``costs`` is required when the model reads ν(τ)."""
    if not isinstance(model, FeedbackModel):
        raise ValueError(f"model: expected a FeedbackModel, got {type(model).__name__}")
    if model.depends_on_nu_only and not isinstance(costs, Costs):
        raise ValueError(f"costs: expected a Costs object for a model that reads ν(τ), got {type(costs).__name__}")
    return TrajectoryOracle(model, costs)


# ---------------------------------------------------------------------------------------------------------
# Policy feedback (Section 2.2, second bullet) with ν'(π) = max_n v_{c_n,1}^π(P_1) (Definition 4).


def policy_nu(mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike, *, exact: bool = True) -> Fraction | float:
    """ν'(π) = max_n v^π_{c_n,1}(P_1) (Definition 4); thresholds do not enter (as in :func:`expected_costs`).

    Args:
        mdp: the MDP.
        policy: Markov policy ``(H, S, A)``.
        costs: the costs ``(N, S, A, S)``.
        exact: compute in rational arithmetic, so that ν'(π) = 0 and its sign are decided exactly (Proposition 4's
            construction sits exactly at ν'(π) = 0). Costs are exact (:mod:`clhf_exact.costs`). Each probability
            in P_1, P and π is read by the rule costs follow: the shortest fraction (denominator ≤ 10^6) whose
            nearest double is the float, else the float's exact binary value; each row is then divided by its exact
            sum, since rows of arbitrary floats sum to 1 only up to rounding. So (1 − p)/2 = 0.35 is read as 7/20,
            and Proposition 4 at p = 0.3 gives ν'(π) = 0, not the 3e-17 that the binary value of 0.35 would.
            ``False`` uses floating point (:func:`expected_costs`), for MDPs too large for rationals.

    Returns:
        a :class:`fractions.Fraction` if ``exact``, else a float.
    """
    costs = as_costs(costs, mdp=mdp)
    if not exact:
        return float(np.max(expected_costs(mdp, policy, costs)))
    policy = as_policy(policy, mdp)
    if not isinstance(policy, MarkovPolicy):
        raise ValueError("policy: expected a Markov policy (H, S, A) for exact ν'(π), got a cost-augmented policy")

    def rational(array):
        values = np.vectorize(_probability_fraction, otypes=[object])(array)
        return values / values.sum(axis=-1, keepdims=True)

    transition = rational(mdp.transition)
    per_pair = [
        (transition * (costs.integer_values[n].astype(object) * Fraction(1, costs.scale))).sum(axis=2)
        for n in range(costs.n_constraints)
    ]  # E[c_n(s, a, S') | s, a], each (S, A)
    distribution = rational(mdp.initial)
    totals = [Fraction(0)] * costs.n_constraints
    for h in range(mdp.horizon):
        flow = distribution[:, None] * rational(policy.probs[h])
        totals = [total + (flow * pair).sum() for total, pair in zip(totals, per_pair, strict=True)]
        distribution = (flow[:, :, None] * transition).sum(axis=(0, 1))
    return max(totals)


def _probability_fraction(value: float) -> Fraction:
    return to_fraction("probability", value, strict=False)


@dataclasses.dataclass(frozen=True)
class PolicyFeedback:
    """Policy feedback ρ'(+1 | π) = g(ν'(π)) for a ν-model g (Section 2.2, Definition 4).

    Args:
        model: the :class:`NuFeedback` g, applied to ν'(π) instead of ν(τ).
        exact: compute ν'(π) in rational arithmetic (see :func:`policy_nu`); g then sees the correctly rounded
            float, whose sign, and whether it is 0, are exact.
    """

    model: NuFeedback
    exact: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.model, NuFeedback):
            raise ValueError(f"model: expected a NuFeedback model, got {type(self.model).__name__}")

    def nu(self, mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike) -> Fraction | float:
        """ν'(π)."""
        return policy_nu(mdp, policy, costs, exact=self.exact)

    def prob_positive(self, mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike) -> float:
        """ρ'(+1 | π)."""
        return float(self.model.prob_positive(float(self.nu(mdp, policy, costs))))

    def oracle(self, mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike) -> bool:
        """I(2ρ'(+1 | π) − 1 > 0) (Proposition 2, policy half)."""
        return bool(self.model.oracle(float(self.nu(mdp, policy, costs))))

    def sample(
        self, mdp: FiniteMDP, policy: PolicyLike, costs: CostsLike, rng: np.random.Generator, size: int = 1
    ) -> np.ndarray:
        """``size`` independent labels y ~ ρ'(· | π), int8 ``(size,)``."""
        size = check_positive_int("size", size)
        return _labels_from(np.full(size, self.prob_positive(mdp, policy, costs)), check_rng(rng))


# ---------------------------------------------------------------------------------------------------------
# Assumption 1, checked exactly.


@dataclasses.dataclass(frozen=True, eq=False)
class Assumption1Witness:
    """Trajectories (or ν values) on which a condition fails.

    Attributes:
        condition: ``"order"`` (ρ(τ) ≥ ρ(τ') ⟺ ν(τ) ≥ ν(τ')), ``"one-half"`` (ρ(τ) = 1/2 ⟺ ν(τ) = 0) or
            ``"oracle"`` (I(2ρ(τ) − 1 > 0) = I(ν(τ) > 0), what Proposition 2 uses).
        nu: ν of each witness, exact fractions (one entry, or two for ``"order"``).
        rho: ρ(+1 | ·) of each witness.
        states: ``(W, H+1)`` witness trajectories, or ``None`` when only ν values were checked.
        actions: ``(W, H)`` or ``None``.
        explanation: the failure in words.
    """

    condition: str
    nu: tuple
    rho: tuple
    states: np.ndarray | None
    actions: np.ndarray | None
    explanation: str

    def __str__(self) -> str:
        return self.explanation


@dataclasses.dataclass(frozen=True, eq=False)
class Assumption1Check:
    """The outcome of :func:`check_assumption_1`.

    Attributes:
        holds: both parts of Assumption 1 hold on every pair of checked trajectories.
        order_holds: ρ(+1 | τ) ≥ ρ(+1 | τ') ⟺ ν(τ) ≥ ν(τ') for all pairs.
        one_half_holds: ρ(+1 | τ) = 1/2 ⟺ ν(τ) = 0 for all τ.
        oracle_exact: I(2ρ(+1 | τ) − 1 > 0) = I(ν(τ) > 0) for all τ — not part of Assumption 1, but the only
            property Proposition 2's formula uses.
        zero_attained: some checked trajectory has ν(τ) = 0. Only then does Assumption 1 imply ``oracle_exact``.
        method: ``"enumeration"`` (every valid trajectory) or ``"nu-support"`` (every value of ν on valid
            trajectories, from the cost-augmented layered MDP) or ``"values"`` (given ν values).
        n_checked: trajectories (or ν values) checked.
        n_nu_values: distinct values of ν among them.
        witness: the first failing condition's witness (order, then one-half), or ``None`` if Assumption 1 holds.
        order_witness, one_half_witness, oracle_witness: a witness per condition, ``None`` where it holds.
    """

    holds: bool
    order_holds: bool
    one_half_holds: bool
    oracle_exact: bool
    zero_attained: bool
    method: str
    n_checked: int
    n_nu_values: int
    witness: Assumption1Witness | None
    order_witness: Assumption1Witness | None
    one_half_witness: Assumption1Witness | None
    oracle_witness: Assumption1Witness | None

    def __str__(self) -> str:
        state = "holds" if self.holds else f"fails: {self.witness}"
        return f"Assumption 1 {state} ({self.method}, {self.n_checked} checked, {self.n_nu_values} values of ν)"


def _judge(
    keys: np.ndarray,
    nu: list,
    log_odds: np.ndarray,
    rho: np.ndarray,
    method: str,
    states: np.ndarray | None = None,
    actions: np.ndarray | None = None,
) -> Assumption1Check:
    """Decide Assumption 1 on M items from their exact ν and their log-odds ``(M,)``.

    ``keys`` ``(M,)`` are integers ordered and tied exactly as ν, with the sign of ν (D·ν, or a signed rank);
    ``nu`` holds the exact ν of each item (for witnesses); ``states``/``actions`` the trajectories, if any.
    """
    if np.any(np.isnan(log_odds)):
        raise ValueError("model: log ρ(+1 | τ) − log ρ(−1 | τ) is NaN for some trajectory")

    def witness(condition, items, explanation):
        items = [int(i) for i in items]
        return Assumption1Witness(
            condition,
            tuple(nu[i] for i in items),
            tuple(float(rho[i]) for i in items),
            None if states is None else states[items],
            None if actions is None else actions[items],
            explanation,
        )

    def show(i):
        return f"ν = {nu[i]} (ρ(+1) = {float(rho[i]):.6g})"

    order = np.lexsort((log_odds, keys))
    k, lo = keys[order], log_odds[order]
    tied_but_different = (k[:-1] == k[1:]) & (lo[:-1] != lo[1:])
    increasing_not_strictly = (k[:-1] < k[1:]) & (lo[:-1] >= lo[1:])
    order_witness = None
    if np.any(tied_but_different | increasing_not_strictly):
        first = int(np.argmax(tied_but_different | increasing_not_strictly))
        low, high = order[first], order[first + 1]
        if tied_but_different[first]:
            text = (
                f"ν(τ) = ν(τ') but ρ(+1|τ) < ρ(+1|τ'): τ has {show(low)}, τ' has {show(high)}, so "
                "ν(τ) ≥ ν(τ') does not give ρ(+1|τ) ≥ ρ(+1|τ')"
            )
        else:
            text = f"ρ(+1|τ) ≥ ρ(+1|τ') but ν(τ) < ν(τ'): τ has {show(low)}, τ' has {show(high)}"
        order_witness = witness("order", (low, high), text)

    half = log_odds == 0
    zero = keys == 0
    one_half_witness = None
    if np.any(half != zero):
        i = int(np.argmax(half != zero))
        text = f"ν(τ) = 0 but ρ(+1|τ) ≠ 1/2: {show(i)}" if zero[i] else f"ρ(+1|τ) = 1/2 but ν(τ) ≠ 0: {show(i)}"
        one_half_witness = witness("one-half", (i,), text)

    says_violates = log_odds > 0
    oracle_witness = None
    if np.any(says_violates != (keys > 0)):
        i = int(np.argmax(says_violates != (keys > 0)))
        text = f"I(2ρ(+1|τ) − 1 > 0) = {int(says_violates[i])} but I(ν(τ) > 0) = {int(keys[i] > 0)}: {show(i)}"
        oracle_witness = witness("oracle", (i,), text)

    return Assumption1Check(
        holds=order_witness is None and one_half_witness is None,
        order_holds=order_witness is None,
        one_half_holds=one_half_witness is None,
        oracle_exact=oracle_witness is None,
        zero_attained=bool(np.any(zero)),
        method=method,
        n_checked=int(len(keys)),
        n_nu_values=int(len(np.unique(keys))),
        witness=order_witness or one_half_witness,
        order_witness=order_witness,
        one_half_witness=one_half_witness,
        oracle_witness=oracle_witness,
    )


def check_assumption_1(
    model: FeedbackModel,
    mdp: FiniteMDP,
    costs: CostsLike,
    *,
    policy: MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike | None = None,
    method: str = "auto",
    max_trajectories: int = MAX_TRAJECTORIES,
) -> Assumption1Check:
    """Check Assumption 1 exactly for ``model`` on the valid trajectories of ``mdp`` with ``costs``.

    Assumption 1: for all τ, τ', ρ(+1 | τ) ≥ ρ(+1 | τ') ⟺ ν(τ) ≥ ν(τ'), and ρ(+1 | τ) = 1/2 ⟺ ν(τ) = 0. It is
    checked over the set 𝒯 of valid trajectories (Section 2.1), or over those of positive probability under
    ``policy`` if one is given. ν is compared exactly (integer margins D·ν); ρ through the model's log-odds.

    Args:
        model: the feedback model.
        mdp: the MDP.
        costs: :class:`Costs` or an ``(N, S, A, S)`` array, with thresholds θ ``(N,)``.
        policy: optional ``(H, S, A)`` policy whose support restricts the trajectories.
        method: ``"enumeration"`` (every trajectory; any model, tiny MDPs), ``"nu-support"`` (every value of ν
            reachable in the cost-augmented layered MDP; models that depend on ν only, any size), or ``"auto"``
            (the latter whenever the model allows it). For a ν-only model both give the same answer.
        max_trajectories: enumeration limit.
    """
    if not isinstance(model, FeedbackModel):
        raise ValueError(f"model: expected a FeedbackModel, got {type(model).__name__}")
    costs = as_costs(costs, mdp=mdp)
    if method not in ("auto", "enumeration", "nu-support"):
        raise ValueError(f"method: expected 'auto', 'enumeration' or 'nu-support', got {method!r}")
    if method == "auto":
        method = "nu-support" if model.depends_on_nu_only else "enumeration"
    if method == "nu-support":
        if not model.depends_on_nu_only:
            raise ValueError(
                f"method: 'nu-support' needs a model that depends on τ only through ν(τ), got {type(model).__name__}; "
                "use method='enumeration'"
            )
        if policy is None:
            margins = np.unique(
                (layered_mdp(mdp, costs, collapse=False).layers[-1].cumulative - costs.integer_thresholds).max(axis=1)
            )
        else:
            distribution = cumulative_cost_distribution(mdp, policy, costs)
            margins = np.unique((distribution.numerators - costs.integer_thresholds).max(axis=1))
        nu_values = margins / costs.scale
        exact = [Fraction(int(m), costs.scale) for m in margins]
        # depends_on_nu_only promises the ν-array methods of NuFeedback.
        nu_model = cast(NuFeedback, model)
        return _judge(margins, exact, nu_model.log_odds(nu_values), nu_model.prob_positive(nu_values), "nu-support")
    trajectories = enumerate_trajectories(mdp, max_trajectories=max_trajectories)
    states, actions = trajectories.states, trajectories.actions
    if policy is not None:
        support = trajectories.probabilities(mdp, policy) > 0
        states, actions = states[support], actions[support]
    margins = integer_margins(costs, states, actions)
    exact = [Fraction(int(m), costs.scale) for m in margins]
    return _judge(
        margins,
        exact,
        model.trajectory_log_odds(states, actions, costs),
        model.trajectory_prob_positive(states, actions, costs),
        "enumeration",
        states,
        actions,
    )


def check_assumption_1_on_values(model: NuFeedback, nu: npt.ArrayLike | Sequence[Fraction | float]) -> Assumption1Check:
    """Assumption 1 for a ν-model on a finite set of values ``nu`` ``(M,)``, e.g. ν'(π) of some policies.

    Args:
        model: the ν-model.
        nu: the values, as exact numbers (:class:`fractions.Fraction`, int, or floats, each read exactly); the
            model sees their correctly rounded floats.
    """
    if not isinstance(model, NuFeedback):
        raise ValueError(f"model: expected a NuFeedback model, got {type(model).__name__}")
    try:
        exact = sorted({Fraction(value) for value in np.asarray(nu, dtype=object).reshape(-1)})
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"nu: expected finite numbers, got {nu!r}") from None
    # Signed ranks: ordered and tied like ν, zero exactly where ν = 0.
    below = sum(value < 0 for value in exact)
    has_zero = any(value == 0 for value in exact)
    keys = np.arange(len(exact)) - below + (0 if has_zero else np.array([value > 0 for value in exact], dtype=np.int64))
    values = np.array([float(value) for value in exact])
    return _judge(keys, exact, model.log_odds(values), model.prob_positive(values), "values")


# ---------------------------------------------------------------------------------------------------------
# Data collection (Figure 1).


@dataclasses.dataclass(frozen=True, eq=False)
class FeedbackDataset:
    """K trajectory–feedback pairs (τ_k, y_k) with ν(τ_k) (Section 2.2).

    Args:
        states: int ``(K, H+1)``, s_1..s_{H+1} of each trajectory.
        actions: int ``(K, H)``.
        labels: y_k ∈ {−1, +1}, ``(K,)`` (stored as int8).
        nu: ν(τ_k), float ``(K,)``, with the exact sign (:meth:`Costs.nu`).

    Arrays are copied and made read-only. :meth:`check_compatible` checks the data against an MDP and costs.
    """

    states: np.ndarray
    actions: np.ndarray
    labels: np.ndarray
    nu: np.ndarray

    def __post_init__(self) -> None:
        states = as_integer_array("states", self.states, 2)
        if states.shape[1] < 2:
            raise ValueError(f"states: expected shape (K, H+1) with H >= 1, got {states.shape}")
        n_items, horizon = states.shape[0], states.shape[1] - 1
        actions = as_integer_array("actions", self.actions, 2)
        if actions.shape != (n_items, horizon):
            raise ValueError(f"actions: expected shape (K, H) = {(n_items, horizon)}, got {actions.shape}")
        labels = as_integer_array("labels", self.labels, 1)
        if labels.shape != (n_items,):
            raise ValueError(f"labels: expected shape (K,) = ({n_items},), got {labels.shape}")
        if not np.all((labels == 1) | (labels == -1)):
            bad = labels[(labels != 1) & (labels != -1)][0]
            raise ValueError(f"labels: expected values in {{-1, +1}}, got {int(bad)}")
        nu = as_float_array("nu", self.nu, (n_items,))
        if np.any(states < 0) or np.any(actions < 0):
            raise ValueError("states, actions: expected non-negative indices, got a negative one")
        labels = labels.astype(np.int8)
        for array in (states, actions, labels):
            array.setflags(write=False)
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "nu", nu)

    def __len__(self) -> int:
        return int(self.states.shape[0])

    @property
    def horizon(self) -> int:
        """H."""
        return int(self.actions.shape[1])

    @property
    def trajectories(self) -> Trajectories:
        return Trajectories(self.states, self.actions)

    @classmethod
    def empty(cls, horizon: int) -> FeedbackDataset:
        """A dataset with K = 0 pairs and horizon H."""
        horizon = check_positive_int("horizon", horizon)
        return cls(
            np.zeros((0, horizon + 1), np.int64), np.zeros((0, horizon), np.int64), np.zeros(0, np.int8), np.zeros(0)
        )

    def extended(self, other: FeedbackDataset) -> FeedbackDataset:
        """This dataset followed by ``other`` (same H)."""
        if not isinstance(other, FeedbackDataset):
            raise ValueError(f"other: expected a FeedbackDataset, got {type(other).__name__}")
        if other.horizon != self.horizon:
            raise ValueError(f"other: expected horizon H = {self.horizon}, got {other.horizon}")
        return FeedbackDataset(
            np.concatenate([self.states, other.states]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.labels, other.labels]),
            np.concatenate([self.nu, other.nu]),
        )

    def check_compatible(self, mdp: FiniteMDP, costs: CostsLike | None = None) -> None:
        """Raise unless every trajectory is valid in ``mdp`` and, if ``costs`` is given, ``nu`` equals ν(τ) exactly."""
        if self.horizon != mdp.horizon:
            raise ValueError(f"dataset: expected horizon H = {mdp.horizon}, got {self.horizon}")
        if np.any(self.states >= mdp.n_states) or np.any(self.actions >= mdp.n_actions):
            raise ValueError(f"dataset: expected states < S = {mdp.n_states} and actions < A = {mdp.n_actions}")
        probability = mdp.initial[self.states[:, 0]] * np.prod(
            mdp.transition[self.states[:, :-1], self.actions, self.states[:, 1:]], axis=1
        )
        if np.any(probability == 0):
            raise ValueError(
                f"dataset: trajectory {int(np.argmax(probability == 0))} is not valid in this MDP (probability 0)"
            )
        if costs is not None:
            costs = as_costs(costs, mdp=mdp)
            expected = costs.nu(self.states, self.actions)
            if not np.array_equal(expected, self.nu):
                k = int(np.argmax(expected != self.nu))
                raise ValueError(f"dataset: nu[{k}] = {self.nu[k]!r}, expected ν(τ_{k}) = {expected[k]!r}")

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the dataset to ``path`` as ``.npz`` (the suffix is appended if missing); returns the path written.

        The write is atomic (:func:`clhf_exact._files.atomic_write`): a reader, or a rerun after a kill, sees the
        previous file or the complete new one, never a truncated archive.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, Any] = {
            "format": np.array(DATASET_FORMAT),
            "states": self.states,
            "actions": self.actions,
            "labels": self.labels,
            "nu": self.nu,
        }
        return atomic_write(path, lambda handle: np.savez(handle, **arrays))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FeedbackDataset:
        """Read a dataset written by :meth:`save`.

        Raises:
            FileNotFoundError: if ``path`` does not exist.
            ValueError: naming the file and what is wrong with it: not a readable ``.npz`` (truncated or
                corrupt), a missing field, another format version, a field of the wrong dtype or shape, or
                values a :class:`FeedbackDataset` refuses (labels not ±1, NaN or infinite ν, negative indices).
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"path: no FeedbackDataset file at {str(path)!r}")
        where = f"path: FeedbackDataset file {str(path)!r}"
        try:
            data = np.load(path, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise ValueError(
                    f"{where}: expected an .npz archive of the fields {_DATASET_FIELDS}, got a "
                    f"single {type(data).__name__} (an .npy file)"
                )
            with data:
                missing = sorted(set(_DATASET_FIELDS) - set(data.files))
                if missing:
                    raise ValueError(
                        f"path: expected a FeedbackDataset file with the fields {_DATASET_FIELDS}, got "
                        f"{str(path)!r} with {sorted(data.files)}, missing {missing}"
                    )
                arrays = {name: data[name] for name in _DATASET_FIELDS}
        except (zipfile.BadZipFile, EOFError, OSError, zlib.error) as error:
            raise ValueError(
                f"{where}: the file is truncated or corrupt, not a readable .npz archive "
                f"({type(error).__name__}: {error})"
            ) from None
        except ValueError as error:
            if str(error).startswith("path: "):
                raise
            # np.load's own refusals: object (pickled) members, a file that is not numpy data at all.
            raise ValueError(f"{where}: the file is corrupt or not a FeedbackDataset ({error})") from None
        version = arrays["format"]
        if version.dtype.kind != "U" or version.shape != () or str(version) != DATASET_FORMAT:
            raise ValueError(f"{where}: expected format version {DATASET_FORMAT!r}, got {version.tolist()!r}")
        for name, kinds, expected in (
            ("states", "iu", "an integer"),
            ("actions", "iu", "an integer"),
            ("labels", "iu", "an integer"),
            ("nu", "f", "a float"),
        ):
            if arrays[name].dtype.kind not in kinds:
                raise ValueError(f"{where}: field {name!r}: expected {expected} array, got dtype {arrays[name].dtype}")
        try:
            return cls(arrays["states"], arrays["actions"], arrays["labels"], arrays["nu"])
        except ValueError as error:
            raise ValueError(f"{where}: {error}") from None


#: The fields of a saved :class:`FeedbackDataset`, in the order :meth:`FeedbackDataset.load` checks them.
_DATASET_FIELDS = ["format", "states", "actions", "labels", "nu"]


def sample_trajectories(
    mdp: FiniteMDP,
    policy: PolicyLike,
    n_trajectories: int,
    rng: np.random.Generator,
) -> Trajectories:
    """K trajectories drawn independently from P^π: S_1 ~ P_1, A_h ~ π_h(· | S_h), S_{h+1} ~ P(· | S_h, A_h).

    A cost-augmented policy π_h(a | S_h, C_h) reads C_h, carried exactly as integers along each trajectory, from
    the costs of its own layered MDP or cost lattice. Draws are made in the same order for both kinds (S_1, then A_h and S_{h+1}
    per step), so a Markov policy seen as a cost-augmented one gives the same trajectories from the same rng.

    Args:
        mdp: the MDP.
        policy: a :class:`MarkovPolicy`, an ``(H, S, A)`` array, an :class:`AugmentedPolicy` or a
            :class:`~clhf_exact.engine.lattice_policy.LatticePolicy` (what the DUAL path returns at scale).
        n_trajectories: K ≥ 0.
        rng: the random generator.

    Returns:
        :class:`Trajectories` with states ``(K, H+1)`` and actions ``(K, H)``.
    """
    policy = as_policy(policy, mdp)
    n_trajectories = check_positive_int("n_trajectories", n_trajectories, minimum=0)
    rng = check_rng(rng)
    markov = isinstance(policy, MarkovPolicy)
    on_lattice = getattr(policy, "is_lattice_policy", False)
    initial_cdf, initial_last = _cumulative(mdp.initial)
    transition_cdf, transition_last = _cumulative(mdp.transition)
    states = np.empty((n_trajectories, mdp.horizon + 1), dtype=np.int64)
    actions = np.empty((n_trajectories, mdp.horizon), dtype=np.int64)
    states[:, 0] = _draw(
        np.broadcast_to(initial_cdf, (n_trajectories, mdp.n_states)), np.full(n_trajectories, initial_last), rng
    )
    if markov:
        markov_cdf, markov_last = _cumulative(cast(MarkovPolicy, policy).probs)
    else:
        # Not Markov, so cost-augmented (as_policy), on the layered MDP or on the cost lattice; mypy does not narrow
        # through the flags.
        if on_lattice:
            lattice_policy = cast(LatticePolicy, policy)
            integer_costs = lattice_policy.lattice.costs.integer_values
        else:
            layered = cast(AugmentedPolicy, policy).layered
            integer_costs = layered.costs.integer_values
        cumulative = np.zeros((n_trajectories, integer_costs.shape[0]), dtype=np.int64)
    for h in range(mdp.horizon):
        s = states[:, h]
        if markov:
            policy_cdf, policy_last = markov_cdf[h, s], markov_last[h, s]
        elif on_lattice:
            policy_cdf, policy_last = _cumulative(lattice_policy.histories_probabilities(h, s, cumulative))
        else:
            policy_cdf, policy_last = _cumulative(
                cast(AugmentedPolicy, policy).probs[h][layered.locate(h, s, cumulative)]
            )
        actions[:, h] = _draw(policy_cdf, policy_last, rng)
        a = actions[:, h]
        states[:, h + 1] = _draw(transition_cdf[s, a], transition_last[s, a], rng)
        if not markov:
            cumulative = cumulative + integer_costs[:, s, a, states[:, h + 1]].T
    return Trajectories(states, actions)


def _label(costs: Costs, model: FeedbackModel, trajectories: Trajectories, rng: np.random.Generator) -> FeedbackDataset:
    labels = model.sample_labels(trajectories.states, trajectories.actions, costs, rng)
    return FeedbackDataset(
        trajectories.states, trajectories.actions, labels, costs.nu(trajectories.states, trajectories.actions)
    )


def collect_iid(
    mdp: FiniteMDP,
    policy: PolicyLike,
    costs: CostsLike,
    model: FeedbackModel,
    n_trajectories: int,
    rng: np.random.Generator,
) -> FeedbackDataset:
    """K trajectories drawn i.i.d. from P^π, each labelled by y ~ ρ(· | τ) (Figure 1 with a fixed generator).

    Args:
        mdp: the MDP.
        policy: the policy that generates (as :func:`sample_trajectories` takes it).
        costs: the true costs (:class:`Costs` or ``(N, S, A, S)``), for ν(τ).
        model: the feedback model ρ.
        n_trajectories: K ≥ 0.
        rng: the random generator (trajectories and labels).
    """
    costs = as_costs(costs, mdp=mdp)
    if not isinstance(model, FeedbackModel):
        raise ValueError(f"model: expected a FeedbackModel, got {type(model).__name__}")
    return _label(costs, model, sample_trajectories(mdp, policy, n_trajectories, rng), rng)


def collect_sequential(
    mdp: FiniteMDP,
    costs: CostsLike,
    model: FeedbackModel,
    n_trajectories: int,
    next_policy: Callable[[FeedbackDataset], MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | npt.ArrayLike],
    rng: np.random.Generator,
) -> FeedbackDataset:
    """Figure 1's adaptive collection: τ_k ~ P^{π_k} with π_k = ``next_policy(D_{k−1})``, then y_k ~ ρ(· | τ_k).

    Args:
        mdp: the MDP.
        costs: the true costs, for ν(τ).
        model: the feedback model ρ (fixed, as Figure 1 requires).
        n_trajectories: K ≥ 0.
        next_policy: maps the dataset collected so far (K = 0, 1, ..., K−1 pairs) to the Markov policy
            ``(H, S, A)`` that draws the next trajectory; it may use every earlier trajectory and label.
        rng: the random generator.
    """
    costs = as_costs(costs, mdp=mdp)
    if not isinstance(model, FeedbackModel):
        raise ValueError(f"model: expected a FeedbackModel, got {type(model).__name__}")
    if not callable(next_policy):
        raise ValueError(f"next_policy: expected a callable dataset -> policy, got {type(next_policy).__name__}")
    n_trajectories = check_positive_int("n_trajectories", n_trajectories, minimum=0)
    dataset = FeedbackDataset.empty(mdp.horizon)
    for _ in range(n_trajectories):
        trajectory = sample_trajectories(mdp, next_policy(dataset), 1, rng)
        dataset = dataset.extended(_label(costs, model, trajectory, rng))
    return dataset


__all__ = [
    "AnnotatorMixture",
    "Assumption1Check",
    "Assumption1Witness",
    "ClearFeedback",
    "FeedbackDataset",
    "FeedbackModel",
    "FlipFeedback",
    "LogisticFeedback",
    "NuFeedback",
    "PolicyFeedback",
    "TrajectoryFeedback",
    "TrajectoryOracle",
    "check_assumption_1",
    "check_assumption_1_on_values",
    "collect_iid",
    "collect_sequential",
    "integer_margins",
    "oracle",
    "policy_nu",
    "sample_trajectories",
]
