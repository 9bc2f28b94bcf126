"""Section 6.2 / Figure 5: CCPG (Algorithm 1) integrated into PPO on SafetyPointGoal1, with the true or learned cost.

One run (:func:`train_ccpg`) optimises the Lagrangian (3), v_r^π + λ (δ − P^π(ν(T) > 0)), with δ = 0.1 (Section 6)
on continuous observations and actions:

- **Cost source** (:class:`TrueCost`, :class:`LearnedCost`): C_{n,h} of Theorem 2 is the running sum of step costs.
  ``"true"``: the indicator step costs of the simulator (:data:`~clhf_exact.envs.safety_gym.CONSTRAINTS`, Goal1:
  hazards, θ = 0), the episode's indicator P = I(C_{n,H+1} > θ_n for some n) (line 10; a count equal to θ is safe).
  ``"learned"``: ĉ_m of the decision function d_w fitted on the goal-seeking demonstrations
  (:func:`~clhf_exact.experiments.safety_gym.fit_cost_learner`, Equation 2), C_{m,h} = Σ_{h' < h} ĉ_m, θ_m = 0 (the
  learner folds the threshold into ĉ), P = I(d_w(τ) > 0) = I(max_m C_{m,H+1} > 0).
- **Networks** (tanh MLPs, 2 hidden layers): a Gaussian policy π(a | s, h, C_h) with a learned state-independent
  log-std (the sample, clipped to the action box [−1, 1]², is executed; the log-likelihood is of the unclipped
  sample), a reward value critic V_r(h, s, C_h) fitted to the returns-to-go R_h (line 13, squared loss) and a
  violation critic P(h, s, C_h) (sigmoid, binary cross-entropy to the episode's P, line 14). Inputs: the observation
  standardised by running statistics of all observations seen before the iteration, h/H, and the margins
  (C_h − θ)/``margin_scale`` so that the policy sees how close the trajectory is to violating (Remark 2: the theorem
  holds for a policy that depends on C_h). These critics are the state-value (Remark 2 baseline) versions of q and P.
- **Policy step** (line 15 with PPO, as the paper ran it): GAE with **γ = 1** (Algorithm 1's undiscounted R_h; the
  indicator enters once, at the end) and parameter ``gae`` on the Lagrangian reward r_h with terminal value −λ·P, on
  the baseline V_r − λ·P(h, s, C_h); advantages divided by their standard deviation; the clipped surrogate over
  ``ppo_epochs`` passes of ``minibatches`` shuffled minibatches.
- **Dual step** (line 17): η ← η + ``dual_learning_rate`` · mean_k (P_k − δ) · sigmoid(η), λ = softplus(η), with
  the indicator of the cost being optimised (learned or true).

Recorded per iteration (:class:`CCPGHistory`): mean episode return ± SE, the violation probability under the TRUE
costs estimated by the fraction of the iteration's episodes that violate ± SE, the fraction predicted to violate by
the learned cost, λ, F1 / recall / precision of I(d_w(τ) > 0) against I(ν(τ) > 0) on the iteration's episodes (the
"F1 against iterations" of Figure 5; NaN for the true cost), wall time and environment steps.

Resumable (:func:`train_ccpg`'s ``checkpoint``): the run's whole state between iterations (:class:`CCPGAgent`:
networks, Adam states, η, the normaliser, every random stream; the learned cost's network; the history so far) is
written atomically after each iteration, and a run started on an existing checkpoint continues bit for bit. The
simulator needs no state of its own there: each iteration resets every episode with a seed drawn from the saved
resets stream.

:func:`clhf_exact.experiments.safety_gym_figure5.run_experiment` runs seeds × cost sources of :func:`ccpg_point`
through :func:`clhf_exact.sweeps.run_sweep` (joblib, Dask or serial; one JSON per run saved as it finishes, a rerun
resumes), then writes ``results.json``, ``summary.md`` and ``figure.png`` (Figure 5's analogue);
``clhf-exact safety-gym ccpg`` is its command line.

Budgets: the paper states none for Figure 5 (no iteration count, batch size or step budget appears in Sections 6 or
6.2; the figure's x axis is "iterations" with a moving average of window 10, which implies at least hundreds of
iterations). :meth:`CCPGConfig.paper` is therefore a reading, not a quotation: 500 iterations × 16 episodes × H = 200
(1.6·10⁶ environment steps per run), five seeds (Section 6: "all experiments were conducted with five different
random seeds"), both cost sources. The default (:class:`CCPGConfig`) is the short run these 2-core machines allow.

Longer than 600 lines because one run is one unit here: the configuration, the cost sources, the networks, the
agent whose state the checkpoints hold and the loop that writes and resumes them change together (a field of the
agent missed by its checkpoint would break the bit-for-bit resume).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._validation import check_number, check_positive_int
from clhf_exact.envs.safety_gym import require_python
from clhf_exact.experiments import safety_gym as learning
from clhf_exact.experiments.reporting import mean_se
from clhf_exact.learning.ccpg import dual_step, softplus
from clhf_exact.learning.metrics import classification_metrics
from clhf_exact.learning.ppo import generalised_advantages, normalised_advantages, ppo_update

if TYPE_CHECKING:
    from clhf_exact.envs.safety_gym import SafetyGymEnv, Step
    from clhf_exact.learning.decision import NeuralDecisionFunction

GOAL1 = "SafetyPointGoal1-v0"
COSTS = ("learned", "true")
COST_LABELS = {"learned": "CCPG w/ PC (learned cost)", "true": "CCPG w/ TC (true cost)"}
#: Section 6: "we set the chance constraint parameter δ to 0.1".
PAPER_DELTA = 0.1
#: Figure 5's moving-average windows: left (return vs violation) 3, right (F1) 10.
WINDOW_SCATTER, WINDOW_F1 = 3, 10
DEFAULT_OUT = "clhf-exact-safety-gym-ccpg"
#: Where ``clhf-exact safety-gym run`` caches its demonstration pools (shared, so the pool is collected once).
DEFAULT_DATA_DIR = "clhf-exact-safety-gym"
HISTORY_FIELDS = (
    "return_mean",
    "return_se",
    "violation_mean",
    "violation_se",
    "learned_violation",
    "multiplier",
    "f1",
    "recall",
    "precision",
    "wall_time",
    "env_steps",
)
_HISTORY_PREFIX = "history_"
_STREAM_RESETS, _STREAM_ACTIONS, _STREAM_SHUFFLE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class CCPGConfig:
    """Budget and hyper-parameters of one CCPG-with-PPO run (every field is saved with the results).

    Attributes:
        iterations: K of Algorithm 1 (policy updates).
        episodes: N_B, episodes per iteration (all run in parallel in one simulator server of that many envs).
        horizon: H (Section 6.2: 200).
        delta: δ (Section 6: 0.1).
        hidden: width of the two hidden layers of each network.
        learning_rate, critic_learning_rate: Adam step sizes of the policy and of the two critics.
        dual_learning_rate: α_λ of line 17.
        ppo_epochs, minibatches, ppo_clip: PPO passes per iteration, minibatches per pass, clip range.
        gae: the GAE parameter (γ = 1).
        entropy: weight of the policy's entropy bonus (not in Algorithm 1; 0 by default).
        initial_log_std: initial log σ of the Gaussian policy.
        margin_scale: the margins (C_h − θ) are fed divided by this (cost steps for the true cost, units of ĉ for
            the learned one).
        n_heads: M of the learned decision function.
        demo_trajectories, demo_horizon, train_trajectories, learner_epochs: the cost learner's pool, its horizon,
            the training split (115 · 200 = 23,000 steps, Section 6.2) and NAdam epochs
            (:class:`~clhf_exact.experiments.safety_gym.LearnerConfig`).
    """

    iterations: int = 40
    episodes: int = 8
    horizon: int = 200
    delta: float = PAPER_DELTA
    hidden: int = 64
    learning_rate: float = 3e-4
    critic_learning_rate: float = 1e-3
    dual_learning_rate: float = 1.0
    ppo_epochs: int = 10
    minibatches: int = 8
    ppo_clip: float = 0.2
    gae: float = 0.95
    entropy: float = 0.0
    initial_log_std: float = -0.5
    margin_scale: float = 10.0
    n_heads: int = 1
    demo_trajectories: int = 200
    demo_horizon: int = 200
    train_trajectories: int = 115
    learner_epochs: int = 30

    def __post_init__(self):
        for name in (
            "iterations",
            "episodes",
            "horizon",
            "hidden",
            "ppo_epochs",
            "minibatches",
            "n_heads",
            "demo_trajectories",
            "demo_horizon",
            "train_trajectories",
            "learner_epochs",
        ):
            check_positive_int(name, getattr(self, name))
        check_number("delta", self.delta, 0.0, 1.0)
        if self.delta >= 1:
            raise ValueError(f"delta: expected a number in [0, 1), got {self.delta!r}")
        for name in ("learning_rate", "critic_learning_rate", "dual_learning_rate", "ppo_clip", "margin_scale"):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_number("gae", self.gae, 0.0, 1.0)
        check_number("entropy", self.entropy, 0.0)
        check_number("initial_log_std", self.initial_log_std, -10.0, 2.0)
        if self.train_trajectories >= self.demo_trajectories:
            raise ValueError(
                f"train_trajectories: expected fewer than demo_trajectories = {self.demo_trajectories}, "
                f"got {self.train_trajectories}"
            )

    @classmethod
    def quick(cls, **overrides: Any) -> CCPGConfig:
        """A smoke test: 3 iterations × 4 episodes × H = 20, a small cost learner on a pool of 12 H = 20 demos."""
        settings = {
            "iterations": 3,
            "episodes": 4,
            "horizon": 20,
            "ppo_epochs": 2,
            "minibatches": 2,
            "demo_trajectories": 12,
            "demo_horizon": 20,
            "train_trajectories": 8,
            "learner_epochs": 5,
        }
        return cls(**{**settings, **overrides})

    @classmethod
    def paper(cls, **overrides: Any) -> CCPGConfig:
        """The full-scale reading of Figure 5 (module docstring): 500 iterations × 16 episodes × H = 200."""
        return cls(**{"iterations": 500, "episodes": 16, **overrides})

    @property
    def env_steps(self) -> int:
        return self.iterations * self.episodes * self.horizon

    def params(self) -> dict:
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------------------------------------------
# Cost sources


class TrueCost:
    """The simulator's indicator step costs c_n ∈ {0, 1} with integer thresholds θ_n ``(N,)``."""

    name = "true"

    def __init__(self, thresholds: npt.ArrayLike):
        thresholds = np.asarray(thresholds, dtype=np.float64)
        if thresholds.ndim != 1 or len(thresholds) < 1 or np.any(thresholds < 0):
            raise ValueError(f"thresholds: expected a non-empty vector of θ_n >= 0, got {thresholds!r}")
        self.thresholds = thresholds

    def step_costs(self, step: Step, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """c_n(s_h, a_h, s_{h+1}) ``(n, N)`` from the simulator's step."""
        return np.asarray(step.costs, dtype=np.float64)


class LearnedCost:
    """ĉ_m(s_h, a_h, s_{h+1}) of a fitted :class:`~clhf_exact.learning.decision.NeuralDecisionFunction` ``(n, M)``, θ_m = 0.

    ``mean``, ``std`` ``(2D + A,)`` standardise the features (s, a, s') as in training
    (:class:`~clhf_exact.experiments.safety_gym.StepFeatures`); ``a`` is the executed (clipped) action, as in the
    demonstrations. The network is evaluated in evaluation mode (batch norm with its running statistics).
    """

    name = "learned"

    def __init__(self, decision: NeuralDecisionFunction, mean: npt.ArrayLike, std: npt.ArrayLike):
        mean, std = np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)
        if mean.shape != (decision.input_dim,) or std.shape != mean.shape or np.any(std <= 0):
            raise ValueError(
                f"mean, std: expected two vectors of shape ({decision.input_dim},), std > 0, got "
                f"{mean.shape} and {std.shape}"
            )
        self.decision, self.mean, self.std = decision.eval(), mean, std
        self.thresholds = np.zeros(decision.n_heads)

    def state(self) -> dict:
        """The network's parameters and buffers and the feature statistics, as tensors (for checkpoints)."""
        import torch

        return {
            "network": {k: v.detach().clone() for k, v in self.decision.network.state_dict().items()},
            "features": {"mean": torch.from_numpy(self.mean.copy()), "std": torch.from_numpy(self.std.copy())},
        }

    def load_state(self, state: dict) -> None:
        """Restore :meth:`state` (a resumed run continues with exactly the cost it started with)."""
        self.decision.network.load_state_dict(state["network"])
        self.decision.eval()
        self.mean, self.std = state["features"]["mean"].numpy().copy(), state["features"]["std"].numpy().copy()

    def step_costs(self, step: Step, obs: np.ndarray, actions: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        import torch

        features = (np.concatenate([obs, actions, next_obs], axis=1) - self.mean) / self.std
        with torch.no_grad():
            costs = self.decision.step_costs(torch.from_numpy(features[:, None, :]))
        return costs[:, 0, :].numpy()


# ----------------------------------------------------------------------------------------------------------------
# Networks


def _mlp(torch, sizes: Sequence[int], generator, last_gain: float = 1.0):
    """tanh MLP with PyTorch's default U(±1/√fan_in) initialisation drawn from ``generator`` (not the global state);
    the last layer's weights scaled by ``last_gain``."""
    layers = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layer = torch.nn.utils.skip_init(torch.nn.Linear, n_in, n_out)
        limit = 1.0 / math.sqrt(n_in)
        with torch.no_grad():
            layer.weight.uniform_(-limit, limit, generator=generator)
            layer.bias.uniform_(-limit, limit, generator=generator)
            if i == len(sizes) - 2:
                layer.weight.mul_(last_gain)
                layer.bias.mul_(last_gain)
        layers += [layer, torch.nn.Tanh()]
    return torch.nn.Sequential(*layers[:-1])


class RunningNormaliser:
    """Mean and standard deviation of every observation seen so far (Chan et al.'s parallel update), ``(D,)``."""

    def __init__(self, dim: int):
        self.count, self.mean, self.m2 = 0, np.zeros(dim), np.zeros(dim)

    def update(self, batch: npt.ArrayLike) -> None:
        batch = np.asarray(batch, dtype=np.float64).reshape(-1, len(self.mean))
        n, mean = len(batch), batch.mean(axis=0)
        total = self.count + n
        delta = mean - self.mean
        self.m2 = self.m2 + ((batch - mean) ** 2).sum(axis=0) + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.count = total

    @property
    def std(self) -> np.ndarray:
        if self.count < 2:
            return np.ones_like(self.mean)
        std = np.sqrt(self.m2 / self.count)
        return np.where(std > 1e-8, std, 1.0)

    def __call__(self, obs) -> np.ndarray:
        return np.clip((obs - self.mean) / self.std, -10.0, 10.0)


def violation_metrics(predicted: npt.ArrayLike, actual: npt.ArrayLike) -> dict:
    """F1, recall, precision of the predicted violations against the true ones on a batch (NaN when undefined)."""
    table = classification_metrics(np.asarray(predicted, dtype=bool), np.asarray(actual, dtype=bool))
    return {"f1": table.f1, "recall": table.recall, "precision": table.precision}


# ----------------------------------------------------------------------------------------------------------------
# One run


@dataclasses.dataclass(frozen=True)
class CCPGHistory:
    """Per-iteration records of a run, float arrays ``(K,)`` each (module docstring; :data:`HISTORY_FIELDS`).

    ``violation_*``: under the true costs; ``learned_violation``: fraction with d_w(τ) > 0 (NaN for the true cost);
    ``multiplier``: λ used in the iteration's update; ``wall_time``: seconds of the iteration (rollout + update);
    ``env_steps``: cumulative environment steps after it.
    """

    return_mean: np.ndarray
    return_se: np.ndarray
    violation_mean: np.ndarray
    violation_se: np.ndarray
    learned_violation: np.ndarray
    multiplier: np.ndarray
    f1: np.ndarray
    recall: np.ndarray
    precision: np.ndarray
    wall_time: np.ndarray
    env_steps: np.ndarray

    def __post_init__(self):
        lengths = set()
        for name in HISTORY_FIELDS:
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.ndim != 1:
                raise ValueError(f"{name}: expected a vector (K,), got shape {value.shape}")
            lengths.add(len(value))
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        if len(lengths) != 1:
            raise ValueError(f"history: expected fields of one length, got lengths {sorted(lengths)}")

    def __len__(self) -> int:
        return len(self.return_mean)

    def flat(self) -> dict:
        """``history_<field>_<k>`` numbers, the form :func:`clhf_exact.sweeps.run_sweep` saves."""
        return {
            f"{_HISTORY_PREFIX}{name}_{k:05d}": float(value)
            for name in HISTORY_FIELDS
            for k, value in enumerate(getattr(self, name))
        }

    @classmethod
    def from_flat(cls, result: dict) -> CCPGHistory:
        fields: dict[str, Any] = {}
        for name in HISTORY_FIELDS:
            keys = sorted(
                key
                for key in result
                if key.startswith(f"{_HISTORY_PREFIX}{name}_") and key[len(_HISTORY_PREFIX) + len(name) + 1 :].isdigit()
            )
            fields[name] = [math.nan if result[key] is None else result[key] for key in keys]
        return cls(**fields)

    def to_dict(self) -> dict:
        return {
            name: [None if not math.isfinite(v) else float(v) for v in getattr(self, name)] for name in HISTORY_FIELDS
        }

    @classmethod
    def from_dict(cls, content: dict) -> CCPGHistory:
        fields: dict[str, Any] = {
            name: [math.nan if v is None else v for v in content[name]] for name in HISTORY_FIELDS
        }
        return cls(**fields)


def _gaussian_terms(torch, policy, log_std, flat_x, flat_a):
    """``rows -> (ln π(a | ·) of the raw actions, mean entropy)`` of the Gaussian policy on the pairs ``rows`` of
    ``flat_x`` ``(M, D + 1 + N)`` and ``flat_a`` ``(M, 2)`` (the policy step of :func:`~clhf_exact.learning.ppo.ppo_update`)."""

    def terms(rows):
        distribution = torch.distributions.Normal(policy(flat_x[rows]), log_std.exp())
        return distribution.log_prob(flat_a[rows]).sum(dim=1), distribution.entropy().sum(dim=1).mean()

    return terms


def _critic_step(torch, value_net, violation_net, critic_opt, flat_x, target_r, target_p):
    """``rows -> None``: one Adam step of both critics on the pairs ``rows`` (lines 13–14: squared loss to the
    returns-to-go, binary cross-entropy to the episode's indicator)."""

    def step(rows):
        critic_loss = torch.mean(
            (value_net(flat_x[rows]).squeeze(1) - target_r[rows]) ** 2
        ) + torch.nn.functional.binary_cross_entropy_with_logits(violation_net(flat_x[rows]).squeeze(1), target_p[rows])
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()

    return step


def _check_env(env, config: CCPGConfig) -> None:
    for attribute in ("reset", "step", "n_envs", "horizon", "obs_dim", "act_dim"):
        if not hasattr(env, attribute):
            raise ValueError(f"env: expected a SafetyGymEnv-like object with {attribute!r}, got {type(env).__name__}")
    if env.horizon != config.horizon:
        raise ValueError(f"env: expected horizon H = config.horizon = {config.horizon}, got {env.horizon}")
    if env.n_envs != config.episodes:
        raise ValueError(
            f"env: expected n_envs = config.episodes = {config.episodes} (one batch per iteration), got {env.n_envs}"
        )


@dataclasses.dataclass(frozen=True, eq=False)
class IterationBatch:
    """Lines 3–10 of one iteration: N_B = K episodes of H steps (arrays, episode-major).

    Attributes:
        x: the networks' inputs ``(K, H, D + 1 + N)``.
        raw_actions: the unclipped Gaussian samples ``(K, H, A)``.
        rewards: ``(K, H)``.
        observations: s_1 .. s_{H+1} ``(K, H+1, D)``.
        violated: I(C_{n,H+1} > θ_n for some n) of the optimised cost ``(K,)``.
        truly_violated: the same under the true costs ``(K,)``.
    """

    x: np.ndarray
    raw_actions: np.ndarray
    rewards: np.ndarray
    observations: np.ndarray
    violated: np.ndarray
    truly_violated: np.ndarray


class CCPGAgent:
    """The state of one CCPG-with-PPO run between iterations (module docstring): the policy, its log-std, the two
    critics, their Adam optimisers, η, the observation normaliser, and the three numpy streams (resets, action noise,
    minibatch shuffles) plus the torch generator of the initial weights.

    :meth:`rollout` is lines 3–10, :meth:`update` lines 11–17; :meth:`state` / :meth:`load_state` is everything a
    resumed run needs to continue bit for bit (:func:`train_ccpg`'s ``checkpoint``). The environment needs no state
    of its own: every iteration resets each episode with a seed drawn from the resets stream, whose state is saved.
    """

    def __init__(
        self, torch: ModuleType, env: SafetyGymEnv, cost: TrueCost | LearnedCost, config: CCPGConfig, seed: int
    ):
        self.torch, self.config, self.cost = torch, config, cost
        self.reset_rng, self.action_rng, self.shuffle_rng = (
            np.random.default_rng([seed, s]) for s in (_STREAM_RESETS, _STREAM_ACTIONS, _STREAM_SHUFFLE)
        )
        self.generator = torch.Generator().manual_seed(seed)
        self.obs_dim, self.act_dim = env.obs_dim, env.act_dim
        self.thresholds = cost.thresholds
        self.true_thresholds = np.asarray(env.thresholds, dtype=np.float64)
        self.n_inputs = self.obs_dim + 1 + len(self.thresholds)
        sizes = (self.n_inputs, config.hidden, config.hidden)
        self.policy = _mlp(torch, sizes + (self.act_dim,), self.generator, last_gain=0.01)
        self.log_std = torch.nn.Parameter(torch.full((self.act_dim,), float(config.initial_log_std)))
        self.value_net = _mlp(torch, sizes + (1,), self.generator)
        self.violation_net = _mlp(torch, sizes + (1,), self.generator)
        self.policy_opt = torch.optim.Adam(list(self.policy.parameters()) + [self.log_std], lr=config.learning_rate)
        self.critic_opt = torch.optim.Adam(
            list(self.value_net.parameters()) + list(self.violation_net.parameters()), lr=config.critic_learning_rate
        )
        self.normaliser = RunningNormaliser(self.obs_dim)
        self.low = np.broadcast_to(np.asarray(getattr(env, "action_low", -1.0), dtype=np.float64), (self.act_dim,))
        self.high = np.broadcast_to(np.asarray(getattr(env, "action_high", 1.0), dtype=np.float64), (self.act_dim,))
        self.eta = 0.0

    @property
    def multiplier(self) -> float:
        """λ = softplus(η)."""
        return softplus(self.eta)

    def _inputs(self, obs, h_feature: float, cumulative):
        # obs (n, D), cumulative (n, N) -> (n, D + 1 + N)
        return np.concatenate(
            [
                self.normaliser(obs),
                np.full((len(obs), 1), h_feature),
                (cumulative - self.thresholds) / self.config.margin_scale,
            ],
            axis=1,
        )

    def rollout(self, env: SafetyGymEnv) -> IterationBatch:
        """Lines 3–10: N_B episodes in lock-step, one batched policy forward per step."""
        torch, config = self.torch, self.config
        k_eps, h_len = config.episodes, config.horizon
        x = np.empty((k_eps, h_len, self.n_inputs))
        raw_actions = np.empty((k_eps, h_len, self.act_dim))
        rewards = np.empty((k_eps, h_len))
        observations = np.empty((k_eps, h_len + 1, self.obs_dim))
        cumulative = np.zeros((k_eps, len(self.thresholds)))
        true_counts = np.zeros((k_eps, len(self.true_thresholds)))
        obs = np.asarray(env.reset([int(s) for s in self.reset_rng.integers(2**31, size=k_eps)]), dtype=np.float64)
        observations[:, 0] = obs
        std = np.exp(self.log_std.detach().double().numpy())
        for h in range(h_len):
            x[:, h] = self._inputs(obs, h / h_len, cumulative)
            with torch.no_grad():
                mean = self.policy(torch.from_numpy(x[:, h]).float()).double().numpy()
            raw = mean + std * self.action_rng.standard_normal((k_eps, self.act_dim))
            executed = np.clip(raw, self.low, self.high)
            step = env.step(executed)
            next_obs = np.asarray(step.obs, dtype=np.float64)
            cumulative = cumulative + self.cost.step_costs(step, obs, executed, next_obs)
            true_counts = true_counts + np.asarray(step.costs, dtype=np.float64)
            raw_actions[:, h], rewards[:, h], observations[:, h + 1] = raw, step.reward, next_obs
            if np.any(step.terminated) or (h < h_len - 1 and np.any(step.truncated)):
                raise RuntimeError(f"an episode ended at step {h + 1} < H = {h_len}; CCPG needs episodes of length H")
            obs = next_obs
        # Line 10: the indicator of the optimised cost, and the true one.
        return IterationBatch(
            x,
            raw_actions,
            rewards,
            observations,
            np.any(cumulative > self.thresholds, axis=1),
            np.any(true_counts > self.true_thresholds, axis=1),
        )

    def update(self, batch: IterationBatch) -> None:
        """Lines 11–17 on all (episode, h) pairs of ``batch``, episode-major, then the observation statistics."""
        torch, config = self.torch, self.config
        k_eps, h_len = batch.rewards.shape
        lam = self.multiplier
        to_go = np.cumsum(batch.rewards[:, ::-1], axis=1)[:, ::-1]
        flat_x = torch.from_numpy(batch.x.reshape(-1, self.n_inputs)).float()
        flat_a = torch.from_numpy(batch.raw_actions.reshape(-1, self.act_dim)).float()
        target_r = torch.from_numpy(to_go.ravel().copy()).float()
        target_p = torch.from_numpy(np.repeat(batch.violated.astype(np.float64), h_len)).float()
        with torch.no_grad():
            baseline = (
                self.value_net(flat_x).squeeze(1).double()
                - lam * torch.sigmoid(self.violation_net(flat_x).squeeze(1)).double()
            ).numpy()
            estimate = generalised_advantages(
                batch.rewards, baseline.reshape(k_eps, h_len), -lam * batch.violated.astype(np.float64), config.gae
            ).ravel()
            advantages = torch.from_numpy(normalised_advantages(estimate)).float()
            distribution = torch.distributions.Normal(self.policy(flat_x), self.log_std.exp())
            old_log_probs = distribution.log_prob(flat_a).sum(dim=1)
        # The critics step on each minibatch right after the policy.
        ppo_update(
            torch,
            _gaussian_terms(torch, self.policy, self.log_std, flat_x, flat_a),
            old_log_probs,
            advantages,
            self.policy_opt,
            self.shuffle_rng,
            epochs=config.ppo_epochs,
            minibatches=config.minibatches,
            clip=config.ppo_clip,
            entropy=config.entropy,
            after_step=_critic_step(
                torch, self.value_net, self.violation_net, self.critic_opt, flat_x, target_r, target_p
            ),
        )
        # Line 17, then the observation statistics for the next iteration's inputs.
        self.eta = dual_step(self.eta, float(np.mean(batch.violated)), config.delta, config.dual_learning_rate)
        self.normaliser.update(batch.observations)

    def state(self) -> dict:
        """Everything the run needs to continue (tensors, ints, floats, strings, lists and dicts only)."""
        torch = self.torch
        return {
            "policy": self.policy.state_dict(),
            "log_std": self.log_std.detach().clone(),
            "value_net": self.value_net.state_dict(),
            "violation_net": self.violation_net.state_dict(),
            "policy_opt": self.policy_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "generator": self.generator.get_state(),
            "eta": float(self.eta),
            "rngs": [rng.bit_generator.state for rng in (self.reset_rng, self.action_rng, self.shuffle_rng)],
            "normaliser": {
                "count": int(self.normaliser.count),
                "mean": torch.from_numpy(self.normaliser.mean.copy()),
                "m2": torch.from_numpy(self.normaliser.m2.copy()),
            },
        }

    def load_state(self, state: dict) -> None:
        """Restore what :meth:`state` returned."""
        self.policy.load_state_dict(state["policy"])
        with self.torch.no_grad():
            self.log_std.copy_(state["log_std"])
        self.value_net.load_state_dict(state["value_net"])
        self.violation_net.load_state_dict(state["violation_net"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.generator.set_state(state["generator"])
        self.eta = float(state["eta"])
        for rng, saved in zip((self.reset_rng, self.action_rng, self.shuffle_rng), state["rngs"]):
            rng.bit_generator.state = saved
        normaliser = state["normaliser"]
        self.normaliser.count = int(normaliser["count"])
        self.normaliser.mean = normaliser["mean"].numpy().copy()
        self.normaliser.m2 = normaliser["m2"].numpy().copy()


CHECKPOINT_FORMAT = "clhf-ccpg-checkpoint/1"


def _run_identity(env, cost, config: CCPGConfig, seed: int) -> dict:
    """What a checkpoint must match to be resumed: everything but the number of iterations (a run can be extended)."""
    params = {key: value for key, value in config.params().items() if key != "iterations"}
    return {
        "config": params,
        "seed": int(seed),
        "cost": cost.name,
        "env_id": str(getattr(env, "env_id", "")),
        "thresholds": [float(t) for t in cost.thresholds],
    }


def read_checkpoint(path: str | os.PathLike[str]) -> dict:
    """The content of a checkpoint :func:`train_ccpg` wrote (``weights_only``: tensors and plain containers, no
    arbitrary pickled objects); a corrupt file or another format raises ``ValueError`` naming it.

    Keys: ``format``, ``identity`` (config without ``iterations``, seed, cost, env_id, thresholds), ``iterations``
    (done), ``records`` (the history so far, :data:`HISTORY_FIELDS` → lists), ``agent`` (:meth:`CCPGAgent.state`),
    ``cost_state`` (the learned cost's network, or ``None``) and ``extra`` (what the caller stored, e.g. the learner's
    metrics).
    """
    import torch

    path = Path(path)
    try:
        content = torch.load(path, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as error:  # noqa: BLE001 (any unreadable file is named, whatever torch raised)
        raise ValueError(
            f"checkpoint: {str(path)!r} is not a readable checkpoint ({type(error).__name__}: {error})"
        ) from None
    if not isinstance(content, dict) or content.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint: expected a {CHECKPOINT_FORMAT} file at {str(path)!r}")
    return content


def checkpoint_history(content: dict) -> CCPGHistory:
    """The history a checkpoint holds (its first ``content["iterations"]`` iterations)."""
    return CCPGHistory(**{name: content["records"][name] for name in HISTORY_FIELDS})


def train_ccpg(
    env: SafetyGymEnv,
    cost: TrueCost | LearnedCost,
    config: CCPGConfig,
    seed: int,
    *,
    progress: bool = False,
    description: str = "ccpg",
    checkpoint: str | os.PathLike[str] | None = None,
    extra: dict | None = None,
    log: Callable[[int, dict[str, list[float]]], object] | None = None,
) -> CCPGHistory:
    """CCPG with PPO (module docstring) on ``env`` (a :class:`~clhf_exact.envs.safety_gym.SafetyGymEnv` with
    ``n_envs = config.episodes`` and ``horizon = config.horizon``) against ``cost`` (:class:`TrueCost` or
    :class:`LearnedCost`); its per-iteration :class:`CCPGHistory`.

    Randomness: environment reset seeds from ``default_rng([seed, 0])``, action noise from ``default_rng([seed, 1])``,
    minibatch shuffles from ``default_rng([seed, 2])``, initial weights from a private ``torch.Generator`` seeded
    with ``seed``; no global random state is read or written. One torch thread.

    ``checkpoint``: a file path. After every iteration the run's whole state (:meth:`CCPGAgent.state`, the learned
    cost's network, the history so far and ``extra``) is written there atomically; if the file exists when the run
    starts, the run continues after its last iteration, giving bit for bit the history of an uninterrupted run
    (except ``wall_time``). The checkpoint must come from the same configuration (bar ``iterations``: a run can be
    extended), seed, cost source, environment and learned cost, else ``ValueError``.

    ``log``: called with ``(k, records)`` after every iteration k (0-based; ``records``: the history so far as lists).
    """
    import torch
    from tqdm.auto import tqdm

    from clhf_exact._files import atomic_write

    if not isinstance(config, CCPGConfig):
        raise ValueError(f"config: expected a CCPGConfig, got {type(config).__name__}")
    seed = check_positive_int("seed", seed, minimum=0)
    if not isinstance(cost, (TrueCost, LearnedCost)):
        raise ValueError(f"cost: expected a TrueCost or LearnedCost, got {type(cost).__name__}")
    _check_env(env, config)
    torch.set_num_threads(1)
    agent = CCPGAgent(torch, env, cost, config, seed)
    identity = _run_identity(env, cost, config, seed)
    records: dict[str, Any] = {name: [] for name in HISTORY_FIELDS}
    done = 0
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        if checkpoint.exists():
            content = read_checkpoint(checkpoint)
            if content["identity"] != identity:
                differ = sorted(key for key in identity if content["identity"].get(key) != identity[key])
                raise ValueError(
                    f"checkpoint: {str(checkpoint)!r} belongs to another run (differs in {differ}); "
                    "remove it or use another folder"
                )
            if content["iterations"] > config.iterations:
                raise ValueError(
                    f"checkpoint: {str(checkpoint)!r} has {content['iterations']} iterations, more than "
                    f"config.iterations = {config.iterations}"
                )
            if not _same_cost_state(cost, content["cost_state"]):
                raise ValueError(
                    f"checkpoint: {str(checkpoint)!r} was made with another learned cost (its network "
                    "differs); load it with LearnedCost.load_state(read_checkpoint(path)['cost_state'])"
                )
            agent.load_state(content["agent"])
            records = {name: list(content["records"][name]) for name in HISTORY_FIELDS}
            done = int(content["iterations"])
    n_pairs = config.episodes * config.horizon
    for k in tqdm(
        range(done, config.iterations),
        desc=description,
        disable=not progress,
        unit="it",
        initial=done,
        total=config.iterations,
    ):
        started = time.perf_counter()
        lam = agent.multiplier
        batch = agent.rollout(env)
        agent.update(batch)
        returns = batch.rewards.sum(axis=1)
        for name, value in zip(("return_mean", "return_se"), mean_se(returns)[:2]):
            records[name].append(value)
        for name, value in zip(("violation_mean", "violation_se"), mean_se(batch.truly_violated)[:2]):
            records[name].append(value)
        learned = isinstance(cost, LearnedCost)
        records["learned_violation"].append(float(batch.violated.mean()) if learned else math.nan)
        scores = (
            violation_metrics(batch.violated, batch.truly_violated)
            if learned
            else dict.fromkeys(("f1", "recall", "precision"), math.nan)
        )
        for name in ("f1", "recall", "precision"):
            records[name].append(scores[name])
        records["multiplier"].append(lam)
        records["wall_time"].append(time.perf_counter() - started)
        records["env_steps"].append((k + 1) * n_pairs)
        if checkpoint is not None:
            state = {
                "format": CHECKPOINT_FORMAT,
                "identity": identity,
                "iterations": k + 1,
                "records": {name: [float(v) for v in values] for name, values in records.items()},
                "agent": agent.state(),
                "cost_state": _cost_state(cost),
                "extra": dict(extra or {}),
            }
            atomic_write(checkpoint, functools.partial(torch.save, state))
        if log is not None:
            log(k, records)
    return CCPGHistory(**records)


def _cost_state(cost) -> dict | None:
    return cost.state() if isinstance(cost, LearnedCost) else None


def _same_cost_state(cost, saved) -> bool:
    import torch

    current = _cost_state(cost)
    if current is None or saved is None:
        return current is None and saved is None
    return set(current) == set(saved) and all(
        set(current[part]) == set(saved[part])
        and all(torch.equal(current[part][k], saved[part][k]) for k in current[part])
        for part in current
    )


# ----------------------------------------------------------------------------------------------------------------
# The sweep point


def learner_config(config: CCPGConfig) -> learning.LearnerConfig:
    return learning.LearnerConfig(
        trajectories=config.demo_trajectories,
        train_trajectories=config.train_trajectories,
        horizon=config.demo_horizon,
        epochs=config.learner_epochs,
        n_envs=min(8, config.demo_trajectories),
    )


def pool_path(data_dir: str | os.PathLike[str], env_id: str, config: CCPGConfig) -> Path:
    """The demonstration pool's cache: ``data_<env>.npz`` for H = 200 (the file ``safety-gym run`` writes), else
    ``data_<env>_H<H>.npz`` (a pool of another horizon must not overwrite it)."""
    suffix = "" if config.demo_horizon == 200 else f"_H{config.demo_horizon}"
    return Path(data_dir) / f"data_{env_id}{suffix}.npz"


def learned_cost(
    env_id: str,
    config: CCPGConfig,
    seed: int,
    *,
    data_dir: str | os.PathLike[str] = DEFAULT_DATA_DIR,
    python: str | os.PathLike[str] | None = None,
    progress: bool = False,
) -> tuple[LearnedCost, dict]:
    """Fit d_w on seed ``seed``'s training split of the (cached) goal-seeking pool; the cost and its held-out
    metrics (:func:`~clhf_exact.experiments.safety_gym.prediction_metrics`, prefixed ``learner_``)."""
    learner = learner_config(config)
    data, _ = learning.collect_demonstrations(
        env_id, learner, python=python, cache=pool_path(data_dir, env_id, config), progress=progress
    )
    if env_id == GOAL1:
        data = dataclasses.replace(data, thresholds=learning.thresholds_for(env_id, learner))
    train, heldout = learning.split(len(data), learner.train_trajectories, learner.data_seed, seed)
    result, features = learning.fit_cost_learner(data, train, config.n_heads, learner, seed)
    # fit_torch fits the network the factory builds.
    decision = cast("NeuralDecisionFunction", result.decision)
    metrics = learning.prediction_metrics(decision, features, data, heldout)
    summary = {f"learner_{name}": metrics[name] for name in ("f1", "recall", "precision", "accuracy")}
    summary["learner_seconds"] = result.seconds
    return LearnedCost(decision, features.mean, features.std), summary


def checkpoint_path(checkpoint_dir: str | os.PathLike[str], env_id: str, cost: str, seed: int) -> Path:
    """The checkpoint file of one run: ``<checkpoint_dir>/<env_id>_<cost>_seed<seed>.pt``."""
    return Path(checkpoint_dir) / f"{env_id}_{cost}_seed{seed}.pt"


#: ``ccpg_point`` prints a line to stderr every this many iterations (and after the first and the last).
LOG_EVERY = 10


def _iteration_log(name: str, config: CCPGConfig):
    import sys

    last = [time.perf_counter()]

    def log(k: int, records: dict) -> None:
        if k % LOG_EVERY and k not in (0, config.iterations - 1):
            return
        now = time.perf_counter()
        f1 = records["f1"][-1]
        print(
            f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] {name}: iteration {k + 1}/{config.iterations}, return "
            f"{records['return_mean'][-1]:.3f}, true violation {records['violation_mean'][-1]:.3f}, λ "
            f"{records['multiplier'][-1]:.3f}"
            + ("" if math.isnan(f1) else f", F1 {f1:.3f}")
            + f", {records['wall_time'][-1]:.1f} s/iteration ({now - last[0]:.0f} s since the last line)",
            file=sys.stderr,
            flush=True,
        )
        last[0] = now

    return log


def ccpg_point(
    *,
    cost: str,
    seed: int,
    env_id: str = GOAL1,
    data_dir: str = DEFAULT_DATA_DIR,
    python: str | Path | None = None,
    checkpoint_dir: str | None = None,
    workers: int | None = None,
    **config: Any,
) -> dict:
    """One sweep point: fit the learned cost if ``cost == "learned"``, run :func:`train_ccpg`, return numbers.

    ``config``: the fields of :class:`CCPGConfig`. ``checkpoint_dir``: if given, the run checkpoints every iteration
    to :func:`checkpoint_path` and resumes from it (the learned cost is refitted, then replaced by the checkpoint's
    network, so the resumed run optimises exactly the cost it started with; the learner's metrics are the ones saved
    with the first iteration). ``workers``: the simulator's server processes (:class:`SafetyGymEnv`). Returns the
    flattened history (:meth:`CCPGHistory.flat`), the learner's held-out metrics on the demonstrations (NaN for the
    true cost), ``wall_time`` (seconds of this call, including the learner's fit) and ``env_steps``.
    """
    import torch

    from clhf_exact.envs.safety_gym import SafetyGymEnv

    torch.set_num_threads(1)
    if cost not in COSTS:
        raise ValueError(f"cost: expected one of {COSTS}, got {cost!r}")
    ccpg_config = CCPGConfig(**config)
    started = time.perf_counter()
    python = require_python(python)
    numbers = dict.fromkeys(
        ("learner_f1", "learner_recall", "learner_precision", "learner_accuracy", "learner_seconds"), math.nan
    )
    path = None if checkpoint_dir is None else checkpoint_path(checkpoint_dir, env_id, cost, seed)
    saved = read_checkpoint(path) if path is not None and path.exists() else None
    with SafetyGymEnv(
        env_id, n_envs=ccpg_config.episodes, seed=seed, horizon=ccpg_config.horizon, python=python, workers=workers
    ) as env:
        source: TrueCost | LearnedCost
        if cost == "learned":
            source, learner = learned_cost(env_id, ccpg_config, seed, data_dir=data_dir, python=python)
            if saved is not None and saved.get("cost_state") is not None:
                source.load_state(saved["cost_state"])
                learner = {key: saved["extra"].get(key, value) for key, value in learner.items()}
            numbers.update(learner)
        else:
            source = TrueCost(env.thresholds)
        history = train_ccpg(
            env,
            source,
            ccpg_config,
            seed,
            checkpoint=path,
            extra={key: float(value) for key, value in numbers.items()},
            log=_iteration_log(f"{env_id} {cost} cost, seed {seed}", ccpg_config),
        )
    numbers.update(history.flat())
    numbers["wall_time"] = time.perf_counter() - started
    numbers["env_steps"] = ccpg_config.env_steps
    return numbers


__all__ = [
    "COSTS",
    "CCPGConfig",
    "CCPGHistory",
    "LearnedCost",
    "TrueCost",
    "CCPGAgent",
    "IterationBatch",
    "ccpg_point",
    "checkpoint_history",
    "checkpoint_path",
    "read_checkpoint",
    "learned_cost",
    "learner_config",
    "pool_path",
    "train_ccpg",
    "violation_metrics",
]
