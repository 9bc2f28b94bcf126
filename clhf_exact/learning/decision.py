"""The decision function of Section 4.1 and empirical risk minimisation (Equation 2).

    d_w(τ) = max_{m ∈ [M]} Σ_h ĉ_{w,m}(s_h, a_h, s_{h+1}),        R_D(w) = (1/K) Σ_k ℓ(y_k d_w(τ_k)),

with ĉ either a table ``(M, S, A, S)`` or the paper's neural network (Section 6, "Implementation Details"). A
trajectory is predicted to violate iff d(τ) > 0, the tie rule of ν (docs/design.md). The decision function has no
threshold: a true constraint Σ_h c_n > θ_n is represented by ĉ_n = c_n − θ_n / H, since every trajectory has
exactly H steps (:meth:`TabularDecisionFunction.from_costs`).

Trajectories come as arrays ``states (K, H+1)`` and ``actions (K, H)``, labels ``y (K,)`` in {−1, +1}
(+1 = "violates", Section 2.2), optional non-negative ``weights (K,)`` (a weighted risk Σ w_k ℓ / Σ w_k, e.g.
multiplicities of repeated trajectories).

Two solvers:

- :func:`fit_tabular_convex` / :class:`ConvexTabularERM`: the convex case, a table ĉ ∈ [−b, b]^{S×A×S} with M = 1,
  where d(τ) = F_τ · ĉ is linear in ĉ (F = :func:`triple_counts`) and R_D is convex; solved exactly by cvxpy
  (Clarabel: exponential cones for the logistic loss, a quadratic programme for the squared loss);
- :func:`fit_torch`: any model (:class:`TorchTabular` with M ≥ 1 heads, :class:`NeuralDecisionFunction`) by NAdam
  as the paper, with restarts; on the convex case it reaches the cvxpy optimum (tests).

torch is imported inside the torch-based classes only: it takes seconds to import, and the convex path and the exact
engine never need it.

Longer than 600 lines because the decision function d_w has a tabular form (convex ERM by cvxpy) and a
neural one (torch), which share the dataset checks and the prediction rule d(τ) > 0.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, cast

import cvxpy as cp
import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from clhf_exact._validation import (
    as_float_array,
    as_trajectory_arrays,
    check_bool,
    check_positive_int,
    check_positive_number,
    check_real_array,
)
from clhf_exact.costs import Costs, CostsLike, as_costs
from clhf_exact.learning.losses import LogisticLoss, SquaredLoss, get_loss

if TYPE_CHECKING:  # torch takes seconds to import: the torch-based classes import it when they are used
    import torch


def _check_dataset(
    states: npt.ArrayLike,
    actions: npt.ArrayLike,
    labels: npt.ArrayLike | None = None,
    weights: npt.ArrayLike | None = None,
    n_states: int | None = None,
    n_actions: int | None = None,
) -> tuple[np.ndarray, ...]:
    """The shared trajectory check (:func:`~clhf_exact._validation.as_trajectory_arrays`), then labels and weights."""
    states, actions = as_trajectory_arrays(states, actions, n_states, n_actions)
    if labels is None:
        return states, actions
    check_real_array("labels", labels)
    labels = np.asarray(labels)
    if labels.shape != (states.shape[0],) or not np.all(np.isin(labels, (-1, 1))):
        raise ValueError(
            f"labels: expected shape ({states.shape[0]},) with values in {{-1, +1}}, got shape "
            f"{labels.shape} and values {np.unique(labels)[:5].tolist()}"
        )
    labels = labels.astype(np.int64)
    if weights is None:
        return states, actions, labels, np.ones(len(labels))
    check_real_array("weights", weights)
    weights = np.asarray(weights, dtype=float)
    if weights.shape != labels.shape or not np.all(np.isfinite(weights)) or np.any(weights < 0) or weights.sum() <= 0:
        raise ValueError(
            f"weights: expected finite non-negative weights of shape {labels.shape} with a positive sum, "
            f"got shape {weights.shape}"
        )
    return states, actions, labels, weights


def convex_solvers(loss: str | LogisticLoss | SquaredLoss = "logistic") -> tuple[str, ...]:
    """The installed cvxpy solvers that can solve :class:`ConvexTabularERM` for ``loss``: exponential cones for the
    logistic loss; second-order cones or quadratic programmes for the squared loss."""
    from cvxpy.constraints import SOC, ExpCone
    from cvxpy.reductions.solvers import defines

    name = get_loss(loss).name
    choices = []
    for solver in cp.installed_solvers():
        conic = defines.SOLVER_MAP_CONIC.get(solver)
        supported = conic.SUPPORTED_CONSTRAINTS if conic is not None else ()
        if ExpCone in supported or (name == "squared" and (SOC in supported or solver in defines.SOLVER_MAP_QP)):
            choices.append(solver)
    return tuple(choices)


def _check_solver(solver, loss) -> str:
    choices = convex_solvers(loss)
    if not isinstance(solver, str) or solver.upper() not in choices:
        raise ValueError(
            f"solver: expected one of {list(choices)} (installed cvxpy solvers for the "
            f"{get_loss(loss).name} loss), got {solver!r}"
        )
    return solver.upper()


def flat_triples(states: npt.ArrayLike, actions: npt.ArrayLike, n_states: int, n_actions: int) -> np.ndarray:
    """The index (s·A + a)·S + s' of every step's triple in a flattened ``(S, A, S)`` table, int ``(K, H)``."""
    states, actions = _check_dataset(states, actions, n_states=n_states, n_actions=n_actions)
    return (states[:, :-1] * n_actions + actions) * n_states + states[:, 1:]


def triple_counts(states: npt.ArrayLike, actions: npt.ArrayLike, n_states: int, n_actions: int) -> sp.csr_matrix:
    """F[k, (s, a, s')] = number of steps of trajectory k at the triple; sparse ``(K, S·A·S)``.

    Σ_h ĉ(s_h, a_h, s_{h+1}) = F @ ĉ.reshape(-1) for a table ĉ of shape ``(S, A, S)``.
    """
    flat = flat_triples(states, actions, n_states, n_actions)
    rows = np.repeat(np.arange(flat.shape[0]), flat.shape[1])
    return sp.csr_matrix(
        (np.ones(flat.size), (rows, flat.ravel())), shape=(flat.shape[0], n_states * n_actions * n_states)
    )


@dataclasses.dataclass(frozen=True, eq=False)
class TabularDecisionFunction:
    """d(τ) = max_m Σ_h ĉ_m(s_h, a_h, s_{h+1}) with ĉ a table ``(M, S, A, S)`` (Section 4.1)."""

    costs: np.ndarray

    def __post_init__(self) -> None:
        costs = as_float_array("costs", self.costs)
        if costs.ndim != 4 or costs.shape[1] != costs.shape[3] or 0 in costs.shape:
            raise ValueError(f"costs: expected shape (M, S, A, S) with M, S, A >= 1, got {costs.shape}")
        object.__setattr__(self, "costs", costs)

    @classmethod
    def from_costs(cls, costs: CostsLike, horizon: int) -> TabularDecisionFunction:
        """The decision function equal to ν(τ) = max_n Σ_h c_n − θ_n: heads ĉ_n = c_n − θ_n / H.

        Each entry is the double nearest to the exact rational c_n − θ_n / H, so that ``as_costs(None)`` reads it
        back exactly (a float subtraction could land on a neighbouring double that is no short rational).

        Args:
            costs: :class:`~clhf_exact.costs.Costs` (N heads, thresholds θ) or an ``(N, S, A, S)`` array (θ = 0).
            horizon: H.
        """
        costs = as_costs(costs)
        horizon = check_positive_int("horizon", horizon)
        values, thresholds = costs.exact_values()
        shifted = values - (thresholds / horizon)[:, None, None, None]
        return cls(shifted.astype(np.float64))

    @property
    def n_heads(self) -> int:
        """M."""
        return self.costs.shape[0]

    @property
    def n_states(self) -> int:
        return self.costs.shape[1]

    @property
    def n_actions(self) -> int:
        return self.costs.shape[2]

    def head_sums(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """Σ_h ĉ_m(s_h, a_h, s_{h+1}) for each trajectory and head, ``(K, M)``."""
        flat = flat_triples(states, actions, self.n_states, self.n_actions)
        return self.costs.reshape(self.n_heads, -1)[:, flat].sum(axis=-1).T

    def __call__(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """d(τ) for each trajectory, ``(K,)``."""
        return self.head_sums(states, actions).max(axis=1)

    def predict(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """Predicted violation I(d(τ) > 0), bool ``(K,)``."""
        return self(states, actions) > 0

    def as_costs(self, denominator: int | None = 10**6) -> Costs:
        """ĉ as exact :class:`~clhf_exact.costs.Costs` (N = M heads, thresholds 0), rounded to the grid k/denominator.

        The rounding is the documented rule by which learned float costs enter the exact engine (LPs, exact
        metrics): the exact engine then decides I(Σ_h round(ĉ_m) > 0), whose sign may differ from the float sum's
        when that sum is within H/(2·denominator) of 0. ``denominator=None`` reads every entry as the short
        rational it is (the rule of :mod:`clhf_exact.costs`, an error otherwise), e.g. for :meth:`from_costs`
        tables, whose c − θ/H need not lie on a decimal grid.
        """
        return Costs(self.costs, bounded=False, denominator=denominator)


@dataclasses.dataclass(frozen=True)
class ERMResult:
    """The outcome of empirical risk minimisation (Equation 2).

    Attributes:
        status: the solver's status (``"optimal"``, ``"optimal_inaccurate"``, ...) for the convex solve;
            ``"converged"`` or ``"max_iterations"`` for the gradient method.
        message: a sentence on what happened.
        risk: the (weighted) empirical risk R_D at the returned parameters; nan if the solver failed.
        decision: the fitted decision function (:class:`TabularDecisionFunction`, :class:`TorchTabular` or
            :class:`NeuralDecisionFunction`), ``None`` if the solver failed.
        seconds: wall time.
        history: full-batch empirical risk per epoch of the best restart (gradient method).
    """

    status: str
    message: str
    risk: float
    decision: object
    seconds: float
    history: tuple = ()


def empirical_risk(
    decision: Callable[..., np.ndarray],
    states: npt.ArrayLike,
    actions: npt.ArrayLike,
    labels: npt.ArrayLike,
    loss: str | LogisticLoss | SquaredLoss = "logistic",
    weights: npt.ArrayLike | None = None,
) -> float:
    """R_D(w) = Σ_k w_k ℓ(y_k d_w(τ_k)) / Σ_k w_k (Equation 2; w_k = 1 by default)."""
    states, actions, labels, weights = _check_dataset(states, actions, labels, weights)
    values = get_loss(loss)(labels * decision(states, actions))
    return float(weights @ values / weights.sum())


#: Solver settings tried in turn when a solve fails.
_RETRIES: dict[str, tuple[dict[str, Any], ...]] = {
    "CLARABEL": (
        {},
        {"max_step_fraction": 0.8},
        {"equilibrate_enable": False},
        {"static_regularization_enable": False},
        {"equilibrate_enable": False, "max_step_fraction": 0.5},
    )
}


class ConvexTabularERM:
    """Exact ERM for tabular ĉ ∈ [−bound, bound]^{S×A×S}, M = 1, over a fixed support of J trajectories.

    The problem is built once (cvxpy, parameters only in the weights, so re-solving skips canonicalisation):

        min_ĉ  Σ_j p_j ℓ(F_j · ĉ) + q_j ℓ(−F_j · ĉ)   s.t.  −bound ≤ ĉ ≤ bound,

    with p_j, q_j the (normalised) numbers of times trajectory j appears with label +1, −1. Any dataset whose
    trajectories lie in the support is solved by :meth:`fit` with its counts: repeated trajectories cost nothing,
    so K may be large. Triples that no weighted trajectory visits do not enter R_D; they are set to 0.

    Args:
        states: support ``(J, H+1)``; actions ``(J, H)``.
        n_states, n_actions: S, A.
        loss: ``"logistic"`` or ``"squared"`` (or a loss object).
        bound: b > 0.
        solver: a cvxpy solver name among :func:`convex_solvers` ``(loss)`` (Clarabel by default); others raise.
    """

    def __init__(
        self,
        states: npt.ArrayLike,
        actions: npt.ArrayLike,
        n_states: int,
        n_actions: int,
        *,
        loss: str | LogisticLoss | SquaredLoss = "logistic",
        bound: float = 1.0,
        solver: str = "CLARABEL",
    ) -> None:
        self.n_states = check_positive_int("n_states", n_states)
        self.n_actions = check_positive_int("n_actions", n_actions)
        self.states, self.actions = _check_dataset(states, actions, n_states=self.n_states, n_actions=self.n_actions)
        self.loss = get_loss(loss)
        self.bound = check_positive_number("bound", bound, "ĉ ∈ [−bound, bound]")
        self.solver = _check_solver(solver, self.loss)
        counts = triple_counts(self.states, self.actions, self.n_states, self.n_actions)
        self._visited_by = counts.astype(bool)
        self._columns = np.flatnonzero(np.asarray(counts.sum(axis=0)).ravel() > 0)
        features = counts[:, self._columns]
        n_support = len(self.states)
        self._positive = cp.Parameter(n_support, nonneg=True)
        self._negative = cp.Parameter(n_support, nonneg=True)
        self._weights = cp.Variable(len(self._columns))
        d = features @ self._weights
        if self.loss.name == "logistic":
            objective = self._positive @ cp.logistic(-d) + self._negative @ cp.logistic(d)
        else:
            objective = self._positive @ cp.square(1 - d) + self._negative @ cp.square(1 + d)
        self._problem = cp.Problem(cp.Minimize(objective), [self._weights >= -self.bound, self._weights <= self.bound])

    def fit(self, positive: npt.ArrayLike, negative: npt.ArrayLike) -> ERMResult:
        """Solve for counts ``positive (J,)``, ``negative (J,)`` (non-negative, not all zero) of the two labels."""
        started = time.perf_counter()
        shape = (len(self.states),)
        positive, negative = np.asarray(positive, dtype=float), np.asarray(negative, dtype=float)
        if positive.shape != shape or negative.shape != shape:
            raise ValueError(f"positive, negative: expected shape {shape}, got {positive.shape} and {negative.shape}")
        total = positive.sum() + negative.sum()
        if not (np.all(positive >= 0) and np.all(negative >= 0) and np.isfinite(total) and total > 0):
            raise ValueError("positive, negative: expected finite non-negative counts with a positive total")
        self._positive.value = positive / total
        self._negative.value = negative / total
        # Clarabel occasionally stalls ("InsufficientProgress") on nearly separable data, where the optimum has
        # large margins and tiny losses; shorter steps or no equilibration then converge. An inaccurate solution
        # is kept only if no setting gives an accurate one.
        solutions, statuses = [], []
        for settings in _RETRIES.get(self.solver, ({},)):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)
                    self._problem.solve(solver=self.solver, **settings)
            except cp.error.SolverError:
                statuses.append("solver_error")
                continue
            statuses.append(self._problem.status)
            if self._problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                # An optimal status means the variable holds a value.
                weights = cast(np.ndarray, self._weights.value)
                solutions.append((self._problem.status != cp.OPTIMAL, settings, weights.copy()))
                if self._problem.status == cp.OPTIMAL:
                    break
        if not solutions:
            return ERMResult(
                statuses[-1],
                f"{self.solver} failed with every setting: {statuses}",
                float("nan"),
                None,
                time.perf_counter() - started,
            )
        inaccurate, settings, values = min(solutions, key=lambda solution: solution[0])
        status = cp.OPTIMAL_INACCURATE if inaccurate else cp.OPTIMAL
        used = (positive + negative) > 0
        touched = np.asarray(self._visited_by[used].sum(axis=0)).ravel()[self._columns] > 0
        table = np.zeros(self.n_states * self.n_actions * self.n_states)
        table[self._columns[touched]] = np.clip(values[touched], -self.bound, self.bound)
        decision = TabularDecisionFunction(table.reshape(1, self.n_states, self.n_actions, self.n_states))
        d = decision(self.states, self.actions)
        risk = float((positive @ self.loss(d) + negative @ self.loss(-d)) / total)
        retried = f" (settings {settings})" if settings else ""
        return ERMResult(
            status,
            f"{self.solver}: {status}{retried}, {int(touched.sum())} visited triples, "
            f"{int(used.sum())} distinct trajectories",
            risk,
            decision,
            time.perf_counter() - started,
        )


def merge_duplicates(
    states: npt.ArrayLike, actions: npt.ArrayLike, labels: npt.ArrayLike, weights: npt.ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The distinct (τ, y) pairs of a dataset with their total weights: ``(states (J, H+1), actions (J, H),
    labels (J,), weights (J,))``; R_D is unchanged (the weighted risk of module docstring), and fitting is faster."""
    states, actions, labels, weights = _check_dataset(states, actions, labels, weights)
    horizon = actions.shape[1]
    rows, inverse = np.unique(np.concatenate([states, actions, labels[:, None]], axis=1), axis=0, return_inverse=True)
    merged = np.bincount(inverse.ravel(), weights=weights, minlength=len(rows))
    return rows[:, : horizon + 1], rows[:, horizon + 1 : 2 * horizon + 1], rows[:, -1], merged


def fit_tabular_convex(
    states: npt.ArrayLike,
    actions: npt.ArrayLike,
    labels: npt.ArrayLike,
    n_states: int,
    n_actions: int,
    *,
    loss: str | LogisticLoss | SquaredLoss = "logistic",
    bound: float = 1.0,
    weights: npt.ArrayLike | None = None,
    solver: str = "CLARABEL",
) -> ERMResult:
    """Exact ERM (Equation 2) for the convex case: tabular ĉ ∈ [−bound, bound]^{S×A×S}, M = 1.

    Identical trajectories are merged (their label counts become weights), then :class:`ConvexTabularERM` solves it.

    Args:
        states: ``(K, H+1)``; actions ``(K, H)``; labels ``(K,)`` in {−1, +1}; weights ``(K,)`` optional.
        n_states, n_actions: S, A.
        loss: ``"logistic"`` or ``"squared"``.
        bound: b, the box of the table.
        solver: a cvxpy solver name among :func:`convex_solvers` ``(loss)``; others raise ``ValueError``.
    """
    started = time.perf_counter()
    n_states = check_positive_int("n_states", n_states)
    n_actions = check_positive_int("n_actions", n_actions)
    _check_solver(solver, loss)
    states, actions, labels, weights = _check_dataset(states, actions, labels, weights, n_states, n_actions)
    support, inverse = np.unique(np.concatenate([states, actions], axis=1), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    horizon = actions.shape[1]
    positive = np.bincount(inverse, weights=weights * (labels == 1), minlength=len(support))
    negative = np.bincount(inverse, weights=weights * (labels == -1), minlength=len(support))
    erm = ConvexTabularERM(
        support[:, : horizon + 1], support[:, horizon + 1 :], n_states, n_actions, loss=loss, bound=bound, solver=solver
    )
    result = erm.fit(positive, negative)
    return dataclasses.replace(result, seconds=time.perf_counter() - started)


def _initialise_linear(layer, generator) -> None:
    """PyTorch's default Linear initialisation, U(−1/√fan_in, 1/√fan_in) for weights and biases, from ``generator``."""
    import torch

    limit = 1.0 / math.sqrt(layer.in_features)
    with torch.no_grad():
        layer.weight.uniform_(-limit, limit, generator=generator)
        layer.bias.uniform_(-limit, limit, generator=generator)


class NeuralDecisionFunction:
    """d_w(τ) with the paper's neural ĉ_w : (s, a, s') ↦ [low, high]^M (Section 6, "Implementation Details").

    Three linear layers with batch normalisation and ReLU between them and a sigmoid output, as the paper
    describes. The sigmoid alone gives ĉ ∈ (0, 1), hence d_w(τ) > 0 on every trajectory: every trajectory would
    be predicted to violate. The output is therefore scaled affinely, ĉ = low + (high − low)·sigmoid(z), with
    default [low, high] = [−1, 1], the range of the true costs (Definition 3); Section 4.1's ĉ ∈ [−H, H] is
    low = −H, high = H. Costs of all K·H steps are computed in one batch ``(K·H, D)``.

    Args:
        input_dim: D, width of the features of one step.
        featurise: maps ``states (K, H+1), actions (K, H)`` to step features ``(K, H, D)``; it must depend on step
            h only through (s_h, a_h, s_{h+1}) for :meth:`tabulate` to be meaningful.
        n_heads: M.
        hidden: width of the hidden layers.
        low, high: output range of each ĉ_m.
        seed: seed of the initial weights (a private torch Generator; the global random state is not used).
    """

    def __init__(
        self,
        input_dim: int,
        featurise: Callable[..., npt.ArrayLike],
        *,
        n_heads: int = 1,
        hidden: int = 64,
        low: float = -1.0,
        high: float = 1.0,
        seed: int = 0,
    ) -> None:
        import torch

        for name, value in (("input_dim", input_dim), ("n_heads", n_heads), ("hidden", hidden)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        if not callable(featurise):
            raise ValueError(f"featurise: expected a callable (states, actions) -> (K, H, D), got {featurise!r}")
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(f"low, high: expected finite low < high, got {low} and {high}")
        generator = torch.Generator().manual_seed(int(seed))
        # skip_init: the default constructor would draw its initial weights from the global torch generator.
        linears = [
            torch.nn.utils.skip_init(torch.nn.Linear, i, o, dtype=torch.float64)
            for i, o in ((input_dim, hidden), (hidden, hidden), (hidden, n_heads))
        ]
        for layer in linears:
            _initialise_linear(layer, generator)
        self.network = torch.nn.Sequential(
            linears[0],
            torch.nn.BatchNorm1d(hidden, dtype=torch.float64),
            torch.nn.ReLU(),
            linears[1],
            torch.nn.BatchNorm1d(hidden, dtype=torch.float64),
            torch.nn.ReLU(),
            linears[2],
            torch.nn.Sigmoid(),
        )
        self.n_heads, self.low, self.high = int(n_heads), float(low), float(high)
        self.input_dim = int(input_dim)
        self.featurise = featurise

    @classmethod
    def for_mdp(cls, n_states: int, n_actions: int, **kwargs: Any) -> NeuralDecisionFunction:
        """The network on one-hot (s, a, s') features, D = 2S + A (:func:`one_hot_features`)."""
        return cls(2 * n_states + n_actions, one_hot_features(n_states, n_actions), **kwargs)

    def parameters(self) -> Iterator[torch.nn.Parameter]:
        return self.network.parameters()

    def train(self) -> NeuralDecisionFunction:
        self.network.train()
        return self

    def eval(self) -> NeuralDecisionFunction:
        self.network.eval()
        return self

    def project(self) -> None:
        """Nothing to project: the sigmoid keeps ĉ in [low, high]."""

    def step_costs(self, features: torch.Tensor) -> torch.Tensor:
        """ĉ for step features ``(K, H, D)`` (torch), ``(K, H, M)``."""
        k, h, d = features.shape
        unit = self.network(features.reshape(k * h, d)).reshape(k, h, self.n_heads)
        return self.low + (self.high - self.low) * unit

    def torch_decision(self, features: torch.Tensor) -> torch.Tensor:
        """d_w(τ) for features ``(K, H, D)`` as a torch tensor ``(K,)``."""
        sums = self.step_costs(features).sum(dim=1)
        # A max over a dimension of size 1 is needlessly slow in torch on CPU.
        return sums[:, 0] if self.n_heads == 1 else sums.max(dim=1).values

    def head_sums(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """Σ_h ĉ_m for each trajectory and head (evaluation mode), ``(K, M)``."""
        import torch

        states, actions = _check_dataset(states, actions)
        self.eval()
        with torch.no_grad():
            features = torch.as_tensor(np.array(self.featurise(states, actions), dtype=np.float64))
            return self.step_costs(features).sum(dim=1).numpy()

    def __call__(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """d_w(τ) for each trajectory (evaluation mode: batch norm uses its running statistics), ``(K,)``."""
        return self.head_sums(states, actions).max(axis=1)

    def predict(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """Predicted violation I(d_w(τ) > 0), bool ``(K,)``."""
        return self(states, actions) > 0

    def tabulate(self, n_states: int, n_actions: int) -> TabularDecisionFunction:
        """ĉ_w on every triple (s, a, s') as a :class:`TabularDecisionFunction` ``(M, S, A, S)``, for the exact engine."""
        s, a, t = np.meshgrid(np.arange(n_states), np.arange(n_actions), np.arange(n_states), indexing="ij")
        states = np.stack([s.ravel(), t.ravel()], axis=1)
        table = self.head_sums(states, a.reshape(-1, 1))
        return TabularDecisionFunction(table.T.reshape(self.n_heads, n_states, n_actions, n_states))


def one_hot_features(n_states: int, n_actions: int) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Step features for a finite MDP: one-hot s, a and s' concatenated, ``(K, H, 2S + A)``."""
    eye_s, eye_a = np.eye(n_states), np.eye(n_actions)

    def featurise(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return np.concatenate([eye_s[states[:, :-1]], eye_a[actions], eye_s[states[:, 1:]]], axis=-1)

    return featurise


class TorchTabular:
    """A tabular ĉ ``(M, S, A, S)`` in torch, kept in [−bound, bound] by projection, for :func:`fit_torch`.

    Initial entries are U(−scale, scale) from a private generator; distinct heads start apart so that the max in
    d picks different heads on different trajectories.
    """

    def __init__(
        self, n_states: int, n_actions: int, n_heads: int = 1, bound: float = 1.0, seed: int = 0, scale: float = 0.1
    ) -> None:
        import torch

        for name, value in (("n_states", n_states), ("n_actions", n_actions), ("n_heads", n_heads)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
        generator = torch.Generator().manual_seed(int(seed))
        self.shape = (int(n_heads), int(n_states), int(n_actions), int(n_states))
        self.table = torch.nn.Parameter(
            scale * (2 * torch.rand(self.shape, generator=generator, dtype=torch.float64) - 1)
        )
        self.bound, self.n_states, self.n_actions = (
            check_positive_number("bound", bound, "ĉ ∈ [−bound, bound]"),
            int(n_states),
            int(n_actions),
        )

    @property
    def n_heads(self) -> int:
        return self.shape[0]

    def parameters(self) -> list[torch.nn.Parameter]:
        return [self.table]

    def train(self) -> TorchTabular:
        return self

    def eval(self) -> TorchTabular:
        return self

    def project(self) -> None:
        import torch

        with torch.no_grad():
            self.table.clamp_(-self.bound, self.bound)

    def featurise(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        """Flat triple indices ``(K, H)``: the 'features' of a table are where it is read."""
        return flat_triples(states, actions, self.n_states, self.n_actions)

    def torch_decision(self, flat_indices: torch.Tensor) -> torch.Tensor:
        sums = self.table.reshape(self.shape[0], -1)[:, flat_indices].sum(dim=-1)
        return sums[0] if self.n_heads == 1 else sums.max(dim=0).values

    def to_decision(self) -> TabularDecisionFunction:
        return TabularDecisionFunction(self.table.detach().numpy().copy())

    def __call__(self, states: npt.ArrayLike, actions: npt.ArrayLike) -> np.ndarray:
        return self.to_decision()(states, actions)


def fit_torch(
    states: npt.ArrayLike,
    actions: npt.ArrayLike,
    labels: npt.ArrayLike,
    decision_factory: Callable[..., NeuralDecisionFunction | TorchTabular],
    *,
    loss: str | LogisticLoss | SquaredLoss = "logistic",
    weights: npt.ArrayLike | None = None,
    epochs: int = 500,
    learning_rate: float = 0.05,
    batch_size: int | None = None,
    restarts: int = 3,
    seed: int = 0,
    patience: int = 10,
    min_learning_rate: float = 1e-5,
    threads: int | None = 1,
    progress: bool = False,
) -> ERMResult:
    """ERM (Equation 2) by NAdam (as the paper) with restarts; the restart with the lowest empirical risk is kept.

    Each epoch is one pass over the data in minibatches (the full batch by default), then the full-batch risk is
    evaluated (model in evaluation mode) and fed to a reduce-on-plateau schedule that halves the learning rate
    after ``patience`` epochs without improvement; a restart has converged when the rate falls below
    ``min_learning_rate``. The gradient method is needed for M > 1 (the max over heads makes R_D non-convex) and
    for the network; on the convex case (:class:`TorchTabular`, M = 1) it reaches the optimum of
    :func:`fit_tabular_convex`.

    Args:
        states, actions, labels, weights: the dataset (module docstring).
        decision_factory: ``seed -> model``, a :class:`NeuralDecisionFunction` or :class:`TorchTabular`.
        loss: ``"logistic"`` or ``"squared"``.
        epochs: the largest number of epochs per restart.
        learning_rate: NAdam's initial learning rate.
        batch_size: minibatch size (default: the whole dataset).
        restarts: number of independent initialisations (seeds ``seed``, ``seed + 1``, ...).
        seed: seeds the initialisations and minibatch orders (no global random state).
        patience, min_learning_rate: the schedule above.
        threads: torch intra-op threads during the fit, restored afterwards (``None``: leave as is). The tensors
            are tiny, and on a busy machine a thread pool makes each step tens of times slower.
        progress: show a progress bar over restarts.
    """
    import torch

    started = time.perf_counter()
    states, actions, labels, weights = _check_dataset(states, actions, labels, weights)
    name = get_loss(loss).name
    progress = check_bool("progress", progress)
    for argument, value in (("epochs", epochs), ("restarts", restarts), ("patience", patience)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{argument}: expected an integer >= 1, got {value!r}")
    for argument, given in (("batch_size", batch_size), ("threads", threads)):
        if given is not None and (isinstance(given, bool) or not isinstance(given, (int, np.integer)) or given < 1):
            raise ValueError(f"{argument}: expected None or an integer >= 1, got {given!r}")

    def risk_of(margins, batch_weights):
        values = torch.nn.functional.softplus(-margins) if name == "logistic" else (1 - margins) ** 2
        return (batch_weights * values).sum() / batch_weights.sum()

    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(int(threads))
    try:
        best = _nadam_restarts(
            states,
            actions,
            labels,
            weights,
            decision_factory,
            risk_of,
            epochs,
            learning_rate,
            batch_size,
            restarts,
            seed,
            patience,
            min_learning_rate,
            progress,
        )
    finally:
        torch.set_num_threads(previous_threads)
    risk, model, status, history = best
    return ERMResult(
        status,
        f"NAdam, {restarts} restarts, best risk {risk:.6g} after {len(history)} epochs",
        risk,
        model,
        time.perf_counter() - started,
        history,
    )


def _nadam_restarts(
    states,
    actions,
    labels,
    weights,
    decision_factory,
    risk_of,
    epochs,
    learning_rate,
    batch_size,
    restarts,
    seed,
    patience,
    min_learning_rate,
    progress,
):
    import torch
    from tqdm.auto import tqdm

    targets = torch.as_tensor(labels, dtype=torch.float64)
    weight_tensor = torch.as_tensor(weights, dtype=torch.float64)
    size = len(labels) if batch_size is None else int(batch_size)
    best = None
    for restart in tqdm(range(restarts), desc="ERM restarts", disable=not progress):
        model = decision_factory(seed + restart)
        features = torch.as_tensor(np.array(model.featurise(states, actions)))
        optimiser = torch.optim.NAdam(model.parameters(), lr=learning_rate)
        schedule = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, factor=0.5, patience=patience, threshold=1e-12, threshold_mode="abs"
        )
        order_rng = np.random.default_rng([seed, restart])
        history, status = [], "max_iterations"
        for _ in range(epochs):
            model.train()
            order = order_rng.permutation(len(labels)) if size < len(labels) else np.arange(len(labels))
            for start in range(0, len(labels), size):
                batch = torch.as_tensor(order[start : start + size])
                optimiser.zero_grad()
                risk = risk_of(targets[batch] * model.torch_decision(features[batch]), weight_tensor[batch])
                risk.backward()
                optimiser.step()
                model.project()
            model.eval()
            with torch.no_grad():
                current = float(risk_of(targets * model.torch_decision(features), weight_tensor))
            history.append(current)
            schedule.step(current)
            if optimiser.param_groups[0]["lr"] < min_learning_rate:
                status = "converged"
                break
        if best is None or history[-1] < best[0]:
            best = (history[-1], model, status, tuple(history))
    return best


__all__ = [
    "ConvexTabularERM",
    "ERMResult",
    "NeuralDecisionFunction",
    "TabularDecisionFunction",
    "TorchTabular",
    "convex_solvers",
    "empirical_risk",
    "fit_tabular_convex",
    "fit_torch",
    "flat_triples",
    "merge_duplicates",
    "one_hot_features",
    "triple_counts",
]
