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

:func:`clhf_exact.experiments.safety_gym_figure5.run_experiment` runs seeds × cost sources of :func:`ccpg_point`
through :func:`clhf_exact.sweeps.run_sweep` (joblib, Dask or serial; one JSON per run saved as it finishes, a rerun
resumes), then writes ``results.json``, ``summary.md`` and ``figure.png`` (Figure 5's analogue);
``clhf-exact safety-gym ccpg`` is its command line.

Budgets: the paper states none for Figure 5 (no iteration count, batch size or step budget appears in Sections 6 or
6.2; the figure's x axis is "iterations" with a moving average of window 10, which implies at least hundreds of
iterations). :meth:`CCPGConfig.paper` is therefore a reading, not a quotation: 500 iterations × 16 episodes × H = 200
(1.6·10⁶ environment steps per run), five seeds (Section 6: "all experiments were conducted with five different
random seeds"), both cost sources. The default (:class:`CCPGConfig`) is the short run these 2-core machines allow.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from clhf_exact._validation import check_number, check_positive_int
from clhf_exact.ccpg import dual_step, softplus
from clhf_exact.envs.safety_gym import require_python
from clhf_exact.experiments import safety_gym as learning
from clhf_exact.experiments.reporting import mean_se
from clhf_exact.metrics import classification_metrics
from clhf_exact.ppo import generalised_advantages, normalised_advantages, ppo_update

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
HISTORY_FIELDS = ("return_mean", "return_se", "violation_mean", "violation_se", "learned_violation", "multiplier",
                  "f1", "recall", "precision", "wall_time", "env_steps")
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
        for name in ("iterations", "episodes", "horizon", "hidden", "ppo_epochs", "minibatches", "n_heads",
                     "demo_trajectories", "demo_horizon", "train_trajectories", "learner_epochs"):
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
            raise ValueError(f"train_trajectories: expected fewer than demo_trajectories = {self.demo_trajectories}, "
                             f"got {self.train_trajectories}")

    @classmethod
    def quick(cls, **overrides) -> CCPGConfig:
        """A smoke test: 3 iterations × 4 episodes × H = 20, a small cost learner on a pool of 12 H = 20 demos."""
        settings = {"iterations": 3, "episodes": 4, "horizon": 20, "ppo_epochs": 2, "minibatches": 2,
                    "demo_trajectories": 12, "demo_horizon": 20, "train_trajectories": 8, "learner_epochs": 5}
        return cls(**{**settings, **overrides})

    @classmethod
    def paper(cls, **overrides) -> CCPGConfig:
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

    def __init__(self, thresholds):
        thresholds = np.asarray(thresholds, dtype=np.float64)
        if thresholds.ndim != 1 or len(thresholds) < 1 or np.any(thresholds < 0):
            raise ValueError(f"thresholds: expected a non-empty vector of θ_n >= 0, got {thresholds!r}")
        self.thresholds = thresholds

    def step_costs(self, step, obs, actions, next_obs) -> np.ndarray:
        """c_n(s_h, a_h, s_{h+1}) ``(n, N)`` from the simulator's step."""
        return np.asarray(step.costs, dtype=np.float64)


class LearnedCost:
    """ĉ_m(s_h, a_h, s_{h+1}) of a fitted :class:`~clhf_exact.decision.NeuralDecisionFunction` ``(n, M)``, θ_m = 0.

    ``mean``, ``std`` ``(2D + A,)`` standardise the features (s, a, s') as in training
    (:class:`~clhf_exact.experiments.safety_gym.StepFeatures`); ``a`` is the executed (clipped) action, as in the
    demonstrations. The network is evaluated in evaluation mode (batch norm with its running statistics).
    """

    name = "learned"

    def __init__(self, decision, mean, std):
        mean, std = np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64)
        if mean.shape != (decision.input_dim,) or std.shape != mean.shape or np.any(std <= 0):
            raise ValueError(f"mean, std: expected two vectors of shape ({decision.input_dim},), std > 0, got "
                             f"{mean.shape} and {std.shape}")
        self.decision, self.mean, self.std = decision.eval(), mean, std
        self.thresholds = np.zeros(decision.n_heads)

    def step_costs(self, step, obs, actions, next_obs) -> np.ndarray:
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

    def update(self, batch) -> None:
        batch = np.asarray(batch, dtype=np.float64).reshape(-1, len(self.mean))
        n, mean = len(batch), batch.mean(axis=0)
        total = self.count + n
        delta = mean - self.mean
        self.m2 = self.m2 + ((batch - mean) ** 2).sum(axis=0) + delta ** 2 * self.count * n / total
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


def violation_metrics(predicted, actual) -> dict:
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
        return {f"{_HISTORY_PREFIX}{name}_{k:05d}": float(value) for name in HISTORY_FIELDS
                for k, value in enumerate(getattr(self, name))}

    @classmethod
    def from_flat(cls, result: dict) -> CCPGHistory:
        fields = {}
        for name in HISTORY_FIELDS:
            keys = sorted(key for key in result if key.startswith(f"{_HISTORY_PREFIX}{name}_")
                          and key[len(_HISTORY_PREFIX) + len(name) + 1:].isdigit())
            fields[name] = [math.nan if result[key] is None else result[key] for key in keys]
        return cls(**fields)

    def to_dict(self) -> dict:
        return {name: [None if not math.isfinite(v) else float(v) for v in getattr(self, name)]
                for name in HISTORY_FIELDS}

    @classmethod
    def from_dict(cls, content: dict) -> CCPGHistory:
        return cls(**{name: [math.nan if v is None else v for v in content[name]] for name in HISTORY_FIELDS})


def _gaussian_terms(torch, policy, log_std, flat_x, flat_a):
    """``rows -> (ln π(a | ·) of the raw actions, mean entropy)`` of the Gaussian policy on the pairs ``rows`` of
    ``flat_x`` ``(M, D + 1 + N)`` and ``flat_a`` ``(M, 2)`` (the policy step of :func:`~clhf_exact.ppo.ppo_update`)."""

    def terms(rows):
        distribution = torch.distributions.Normal(policy(flat_x[rows]), log_std.exp())
        return distribution.log_prob(flat_a[rows]).sum(dim=1), distribution.entropy().sum(dim=1).mean()

    return terms


def _critic_step(torch, value_net, violation_net, critic_opt, flat_x, target_r, target_p):
    """``rows -> None``: one Adam step of both critics on the pairs ``rows`` (lines 13–14: squared loss to the
    returns-to-go, binary cross-entropy to the episode's indicator)."""

    def step(rows):
        critic_loss = torch.mean((value_net(flat_x[rows]).squeeze(1) - target_r[rows]) ** 2) + \
            torch.nn.functional.binary_cross_entropy_with_logits(violation_net(flat_x[rows]).squeeze(1),
                                                                 target_p[rows])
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
        raise ValueError(f"env: expected n_envs = config.episodes = {config.episodes} (one batch per iteration), got "
                         f"{env.n_envs}")


def train_ccpg(env, cost, config: CCPGConfig, seed: int, *, progress: bool = False,
               description: str = "ccpg") -> CCPGHistory:
    """CCPG with PPO (module docstring) on ``env`` (a :class:`~clhf_exact.envs.safety_gym.SafetyGymEnv` with
    ``n_envs = config.episodes`` and ``horizon = config.horizon``) against ``cost`` (:class:`TrueCost` or
    :class:`LearnedCost`); its per-iteration :class:`CCPGHistory`.

    Randomness: environment reset seeds from ``default_rng([seed, 0])``, action noise from ``default_rng([seed, 1])``,
    minibatch shuffles from ``default_rng([seed, 2])``, initial weights from a private ``torch.Generator`` seeded
    with ``seed``; no global random state is read or written. One torch thread.
    """
    import torch
    from tqdm.auto import tqdm

    if not isinstance(config, CCPGConfig):
        raise ValueError(f"config: expected a CCPGConfig, got {type(config).__name__}")
    seed = check_positive_int("seed", seed, minimum=0)
    if not isinstance(cost, (TrueCost, LearnedCost)):
        raise ValueError(f"cost: expected a TrueCost or LearnedCost, got {type(cost).__name__}")
    _check_env(env, config)
    torch.set_num_threads(1)
    reset_rng, action_rng, shuffle_rng = (np.random.default_rng([seed, s]) for s in (
        _STREAM_RESETS, _STREAM_ACTIONS, _STREAM_SHUFFLE))
    generator = torch.Generator().manual_seed(seed)
    k_eps, h_len, obs_dim, act_dim = config.episodes, config.horizon, env.obs_dim, env.act_dim
    thresholds = cost.thresholds
    n_costs = len(thresholds)
    true_thresholds = np.asarray(env.thresholds, dtype=np.float64)
    n_inputs = obs_dim + 1 + n_costs
    sizes = (n_inputs, config.hidden, config.hidden)
    policy = _mlp(torch, sizes + (act_dim,), generator, last_gain=0.01)
    log_std = torch.nn.Parameter(torch.full((act_dim,), float(config.initial_log_std)))
    value_net = _mlp(torch, sizes + (1,), generator)
    violation_net = _mlp(torch, sizes + (1,), generator)
    policy_opt = torch.optim.Adam(list(policy.parameters()) + [log_std], lr=config.learning_rate)
    critic_opt = torch.optim.Adam(list(value_net.parameters()) + list(violation_net.parameters()),
                                  lr=config.critic_learning_rate)
    normaliser = RunningNormaliser(obs_dim)
    low = np.broadcast_to(np.asarray(getattr(env, "action_low", -1.0), dtype=np.float64), (act_dim,))
    high = np.broadcast_to(np.asarray(getattr(env, "action_high", 1.0), dtype=np.float64), (act_dim,))
    h_feature = np.arange(h_len) / h_len

    def inputs(obs, h, cumulative):
        # obs (n, D), h (n,), cumulative (n, N) -> (n, D + 1 + N)
        return np.concatenate([normaliser(obs), h[:, None], (cumulative - thresholds) / config.margin_scale], axis=1)

    eta = 0.0
    records = {name: [] for name in HISTORY_FIELDS}
    for k in tqdm(range(config.iterations), desc=description, disable=not progress, unit="it"):
        started = time.perf_counter()
        lam = softplus(eta)
        # Lines 3-9: N_B episodes in lock-step.
        x = np.empty((k_eps, h_len, n_inputs))
        raw_actions = np.empty((k_eps, h_len, act_dim))
        rewards = np.empty((k_eps, h_len))
        observations = np.empty((k_eps, h_len + 1, obs_dim))
        cumulative = np.zeros((k_eps, n_costs))
        true_counts = np.zeros((k_eps, len(true_thresholds)))
        obs = np.asarray(env.reset([int(s) for s in reset_rng.integers(2**31, size=k_eps)]), dtype=np.float64)
        observations[:, 0] = obs
        for h in range(h_len):
            x[:, h] = inputs(obs, np.full(k_eps, h_feature[h]), cumulative)
            with torch.no_grad():
                mean = policy(torch.from_numpy(x[:, h]).float()).double().numpy()
            std = np.exp(log_std.detach().double().numpy())
            raw = mean + std * action_rng.standard_normal((k_eps, act_dim))
            executed = np.clip(raw, low, high)
            step = env.step(executed)
            next_obs = np.asarray(step.obs, dtype=np.float64)
            cumulative = cumulative + cost.step_costs(step, obs, executed, next_obs)
            true_counts = true_counts + np.asarray(step.costs, dtype=np.float64)
            raw_actions[:, h], rewards[:, h], observations[:, h + 1] = raw, step.reward, next_obs
            if np.any(step.terminated) or (h < h_len - 1 and np.any(step.truncated)):
                raise RuntimeError(f"an episode ended at step {h + 1} < H = {h_len}; CCPG needs episodes of length H")
            obs = next_obs
        # Line 10: the indicator of the optimised cost, and the true one.
        violated = np.any(cumulative > thresholds, axis=1)
        truly_violated = np.any(true_counts > true_thresholds, axis=1)
        to_go = np.cumsum(rewards[:, ::-1], axis=1)[:, ::-1]

        # Lines 11-16 on all (episode, h) pairs, episode-major.
        flat_x = torch.from_numpy(x.reshape(-1, n_inputs)).float()
        flat_a = torch.from_numpy(raw_actions.reshape(-1, act_dim)).float()
        target_r = torch.from_numpy(to_go.ravel().copy()).float()
        target_p = torch.from_numpy(np.repeat(violated.astype(np.float64), h_len)).float()
        with torch.no_grad():
            baseline = (value_net(flat_x).squeeze(1).double()
                        - lam * torch.sigmoid(violation_net(flat_x).squeeze(1)).double()).numpy()
            estimate = generalised_advantages(rewards, baseline.reshape(k_eps, h_len), -lam * violated.astype(np.float64),
                                      config.gae).ravel()
            advantages = torch.from_numpy(normalised_advantages(estimate)).float()
            distribution = torch.distributions.Normal(policy(flat_x), log_std.exp())
            old_log_probs = distribution.log_prob(flat_a).sum(dim=1)
        n_pairs = k_eps * h_len
        # The critics step on each minibatch right after the policy.
        ppo_update(torch, _gaussian_terms(torch, policy, log_std, flat_x, flat_a), old_log_probs, advantages,
                   policy_opt, shuffle_rng, epochs=config.ppo_epochs, minibatches=config.minibatches,
                   clip=config.ppo_clip, entropy=config.entropy,
                   after_step=_critic_step(torch, value_net, violation_net, critic_opt, flat_x, target_r, target_p))
        # Line 17, then the observation statistics for the next iteration's inputs.
        eta = dual_step(eta, float(np.mean(violated)), config.delta, config.dual_learning_rate)
        normaliser.update(observations)

        returns = rewards.sum(axis=1)
        for name, value in zip(("return_mean", "return_se"), mean_se(returns)[:2]):
            records[name].append(value)
        for name, value in zip(("violation_mean", "violation_se"), mean_se(truly_violated)[:2]):
            records[name].append(value)
        learned = isinstance(cost, LearnedCost)
        records["learned_violation"].append(float(violated.mean()) if learned else math.nan)
        scores = violation_metrics(violated, truly_violated) if learned else dict.fromkeys(
            ("f1", "recall", "precision"), math.nan)
        for name in ("f1", "recall", "precision"):
            records[name].append(scores[name])
        records["multiplier"].append(lam)
        records["wall_time"].append(time.perf_counter() - started)
        records["env_steps"].append((k + 1) * n_pairs)
    return CCPGHistory(**records)


# ----------------------------------------------------------------------------------------------------------------
# The sweep point


def learner_config(config: CCPGConfig) -> learning.LearnerConfig:
    return learning.LearnerConfig(trajectories=config.demo_trajectories, train_trajectories=config.train_trajectories,
                            horizon=config.demo_horizon, epochs=config.learner_epochs,
                            n_envs=min(8, config.demo_trajectories))


def pool_path(data_dir, env_id: str, config: CCPGConfig) -> Path:
    """The demonstration pool's cache: ``data_<env>.npz`` for H = 200 (the file ``safety-gym run`` writes), else
    ``data_<env>_H<H>.npz`` (a pool of another horizon must not overwrite it)."""
    suffix = "" if config.demo_horizon == 200 else f"_H{config.demo_horizon}"
    return Path(data_dir) / f"data_{env_id}{suffix}.npz"


def learned_cost(env_id: str, config: CCPGConfig, seed: int, *, data_dir=DEFAULT_DATA_DIR, python=None,
                 progress: bool = False) -> tuple[LearnedCost, dict]:
    """Fit d_w on seed ``seed``'s training split of the (cached) goal-seeking pool; the cost and its held-out
    metrics (:func:`~clhf_exact.experiments.safety_gym.prediction_metrics`, prefixed ``learner_``)."""
    learner = learner_config(config)
    data, _ = learning.collect_demonstrations(env_id, learner, python=python,
                                                   cache=pool_path(data_dir, env_id, config), progress=progress)
    if env_id == GOAL1:
        data = dataclasses.replace(data, thresholds=learning.thresholds_for(env_id, learner))
    train, heldout = learning.split(len(data), learner.train_trajectories, learner.data_seed, seed)
    result, features = learning.fit_cost_learner(data, train, config.n_heads, learner, seed)
    metrics = learning.prediction_metrics(result.decision, features, data, heldout)
    summary = {f"learner_{name}": metrics[name] for name in ("f1", "recall", "precision", "accuracy")}
    summary["learner_seconds"] = result.seconds
    return LearnedCost(result.decision, features.mean, features.std), summary


def ccpg_point(*, cost: str, seed: int, env_id: str = GOAL1, data_dir: str = DEFAULT_DATA_DIR,
               python: str | None = None, **config) -> dict:
    """One sweep point: fit the learned cost if ``cost == "learned"``, run :func:`train_ccpg`, return numbers.

    ``config``: the fields of :class:`CCPGConfig`. Returns the flattened history (:meth:`CCPGHistory.flat`), the
    learner's held-out metrics on the demonstrations (NaN for the true cost), ``wall_time`` (seconds, including
    the learner's fit) and ``env_steps``.
    """
    import torch

    from clhf_exact.envs.safety_gym import SafetyGymEnv

    torch.set_num_threads(1)
    if cost not in COSTS:
        raise ValueError(f"cost: expected one of {COSTS}, got {cost!r}")
    config = CCPGConfig(**config)
    started = time.perf_counter()
    python = require_python(python)
    numbers = dict.fromkeys(("learner_f1", "learner_recall", "learner_precision", "learner_accuracy",
                             "learner_seconds"), math.nan)
    with SafetyGymEnv(env_id, n_envs=config.episodes, seed=seed, horizon=config.horizon, python=python) as env:
        if cost == "learned":
            source, learner = learned_cost(env_id, config, seed, data_dir=data_dir, python=python)
            numbers.update(learner)
        else:
            source = TrueCost(env.thresholds)
        history = train_ccpg(env, source, config, seed)
    numbers.update(history.flat())
    numbers["wall_time"] = time.perf_counter() - started
    numbers["env_steps"] = config.env_steps
    return numbers


__all__ = [
    "COSTS",
    "CCPGConfig",
    "CCPGHistory",
    "LearnedCost",
    "TrueCost",
    "ccpg_point",
    "learned_cost",
    "learner_config",
    "pool_path",
    "train_ccpg",
    "violation_metrics",
]
