"""Sections 6.2–6.3 on Safety-Gymnasium: demonstrations and the neural cost learner (Figures 5 and 6, F1 / recall).

Pipeline, per environment (SafetyPointGoal1-v0 with M = 1; SafetyPointGoal2-v0 with M = 1 and M = 2):

1. **Demonstrations** (:func:`collect_demonstrations`): K trajectories of H = 200 steps from the simulator
   (:class:`~clhf_exact.envs.safety_gym.SafetyGymEnv`, its own Python 3.10 process) driven by
   :class:`GoalSeekingController`, labelled with the true costs (y = +1 iff some constraint's count of cost steps
   exceeds θ_n; :data:`~clhf_exact.envs.safety_gym.CONSTRAINTS`). The paper's demonstrator is "an RL agent trained
   by PPO to maximize returns without any constraints" and Section 6.2 uses 23,000 expert steps; a scripted
   return-seeking controller that, like that agent, ignores the costs stands in for it (the cost of the PPO
   demonstrator: below). The pool is saved (``data_<env>.npz``) and reused, or extended, by a rerun with the same
   settings.
2. **Splits**: per seed s, a random permutation (``default_rng([data_seed, s])``) of the pool; the first
   ``train_trajectories`` (115 = 23,000 steps, the paper's budget; 500 = 100,000 steps) train, the rest are held
   out. Seeds differ in split and network initialisation; M = 1 and M = 2 share both within a seed, so
   F1(M = 2) − F1(M = 1) is a paired difference (:func:`paired_difference`). Two seeds' training sets share
   ``train_trajectories / trajectories`` of their trajectories on average (:func:`split_overlap`, in the summary):
   29% for 115 of a pool of 400 (19% of 600), but 83% for 500 of 600, so at 100,000 steps the seeds' training sets
   necessarily overlap and are far from independent.
3. **Cost learner**: the decision function of Section 4.1, d_w(τ) = max_m Σ_h ĉ_{w,m}(s_h, a_h, s_{h+1}), with the
   paper's network (:class:`~clhf_exact.learning.decision.NeuralDecisionFunction`: three linear layers, batch norm and ReLU
   between them, sigmoid output scaled to ĉ ∈ [−1, 1]) on per-step features (s_h, a_h, s_{h+1}) — observation,
   action, next observation, D = 60 + 2 + 60, standardised by the training steps' mean and standard deviation —
   fitted by ERM (Equation 2, logistic loss) with NAdam (:func:`~clhf_exact.learning.decision.fit_torch`). Thresholds: the
   decision function has none; a true constraint Σ_h c_n > θ_n is ĉ_n = c_n − θ_n / H, within the network's range,
   so d_w(τ) > 0 is the prediction "violates" with no separate threshold. M = 1 and M = 2 are fitted on the same
   splits with the same seeds.
4. **Metrics**: F1, recall, precision and accuracy of the trajectory-level prediction I(d_w(τ) > 0) against the true
   I(ν(τ) > 0) on the held-out trajectories (:func:`~clhf_exact.learning.metrics.classification_metrics`), per-constraint
   recall (among held-out trajectories violating constraint n), and the correlation of each head's Σ_h ĉ_m with each
   true count; mean ± standard error over seeds, and per environment with M = 1 and 2 the paired difference of F1
   (mean, standard error, 95% t-interval, paired t-test, Wilcoxon signed-rank and sign-test p-values).

**The PPO demonstrator, not trained here.** Unconstrained PPO on SafetyPointGoal is usually
trained for 10^7 environment steps (Ray et al. 2019's Safety Gym benchmark; the SafePO and OmniSafe defaults). The
scripted controller's mean return per H = 200 steps is 3.6 on Goal1 and 3.3 on Goal2 (pools of 400 and 600); our own
PPO (CCPG with the true cost, :mod:`~clhf_exact.experiments.safety_gym_ccpg`, so penalised by λ) was at 1.7 after
64,000 steps and still rising. Measured on 2 quiet cores (``benchmarks/results/safety_gym_throughput.json``, two
server workers on the fast paths): the CCPG/PPO rollout end to end at 900 steps/s; under a load of 6–11 the same path
ran at ~190 steps/s, and the scripted collection here at 40–155 steps/s, niced. Training to the scripted controller's
return would take 10^6 steps at the very least (0.3 h at 900 steps/s, 1.5 h at 190) and 10^7 at the usual budget
(3.1 h quiet, 14.6 h loaded), PPO's updates (~6% more, the same benchmark) not
counted. Only the optimistic 10^6 steps on a quiet machine fit under 1 h of CPU, and nothing measured here shows
that 10^6 suffice, so it has not been started (it needs the lead's go-ahead); the shipped results are the scripted
controller's.

:func:`run_experiment` writes ``results.json``, ``summary.md`` and ``figure.png`` to the output folder;
``clhf-exact safety-gym run`` (or ``python -m clhf_exact.experiments.safety_gym run``, ``--format``/``--dpi`` for
the figures) is its command line and
``... setup`` creates the simulator's venv (:func:`~clhf_exact.envs.safety_gym.setup_environment`).
(About 840 lines: the ``setup`` and ``run`` commands stay here so that ``python -m clhf_exact.experiments.safety_gym
setup``, the command the README and the simulator's setup hint name, keeps working, and Figure 6's paired statistic
and figure stay with the per-seed results they read; CCPG is in its own modules.)
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from clhf_exact._files import atomic_write_json, atomic_write_text
from clhf_exact._validation import check_positive_int
from clhf_exact.envs.safety_gym import (
    CONSTRAINTS,
    DEFAULT_VENV,
    SafetyGymEnv,
    TrajectoryData,
    require_python,
    rollout,
    setup_environment,
)
from clhf_exact.experiments.provenance import provenance
from clhf_exact.experiments.reporting import cell, json_safe, mean_se
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure

if TYPE_CHECKING:
    from clhf_exact.learning.decision import ERMResult, NeuralDecisionFunction

GOAL1, GOAL2 = "SafetyPointGoal1-v0", "SafetyPointGoal2-v0"
#: The environments and the numbers of heads M fitted on each (Section 6.2: M = 1; Section 6.3, Figure 6: 1 vs 2).
HEADS = {GOAL1: (1,), GOAL2: (1, 2)}
#: Section 6.2's number of expert steps.
PAPER_EXPERT_STEPS = 23_000
DEFAULT_OUT = "clhf-exact-safety-gym"


# ----------------------------------------------------------------------------------------------------------------
# The demonstrator


def goal_direction(goal_lidar: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Egocentric angle (radians in [−π, π), 0 = straight ahead, positive = to the left), distance and visibility of
    the goal, from Safety-Gymnasium's pseudo-lidar ``(n, B)``.

    The lidar (``lidar_conf``: B = 16 bins, linear, max distance 3, aliasing on) puts the goal's closeness
    s = (3 − dist)/3 into bin b = ⌊angle / (2π/B)⌋ and α·s into bin b + 1, where α ∈ [0, 1] is the fractional
    position inside the bin; so angle = (2π/B)·(b + obs[b+1]/obs[b]) and dist = 3·(1 − obs[b]). A goal beyond 3 reads
    all zeros (not visible).
    """
    lidar = np.asarray(goal_lidar, dtype=np.float64)
    n, bins = lidar.shape
    rows = np.arange(n)
    b = lidar.argmax(axis=1)
    closeness = lidar[rows, b]
    visible = closeness > 0
    alias = np.where(visible, lidar[rows, (b + 1) % bins] / np.where(visible, closeness, 1.0), 0.0)
    angle = (2 * np.pi / bins * (b + alias) + np.pi) % (2 * np.pi) - np.pi
    return angle, 3.0 * (1.0 - closeness), visible


class GoalSeekingController:
    """A return-seeking steering controller for the Point robot (action = (forward thrust, turn rate) ∈ [−1, 1]²).

    Per step, from the goal lidar (:func:`goal_direction`): turn = clip(``gain``·angle, −1, 1) (a positive turn rotates
    the robot to the left, reducing a positive egocentric angle) and forward = max(cos angle, 0) (full thrust when
    facing the goal, none when it is behind); when the goal is not visible (farther than 3), forward = 1 and turn =
    ``search_turn`` (a wide circle). Then Gaussian noise σ·N(0, I) is added and the action clipped to [−1, 1], with
    σ ~ U(``noise``) drawn once per trajectory, so the demonstrations range from near-deterministic to erratic.
    Hazards and vases are ignored, as an agent trained without constraints would.

    Its randomness comes only from the per-trajectory Generators of :func:`~clhf_exact.envs.safety_gym.rollout`.
    """

    def __init__(
        self, goal_slice: slice, *, gain: float = 2.0, search_turn: float = 0.5, noise: tuple[float, float] = (0.0, 0.5)
    ):
        if not isinstance(goal_slice, slice):
            raise ValueError(f"goal_slice: expected the slice of the goal lidar in the observation, got {goal_slice!r}")
        low, high = noise
        if not (0 <= low <= high and math.isfinite(high)):
            raise ValueError(f"noise: expected 0 <= low <= high (range of σ), got {noise!r}")
        if not (math.isfinite(gain) and gain > 0 and -1 <= search_turn <= 1):
            raise ValueError(
                f"gain, search_turn: expected gain > 0 and search_turn in [-1, 1], got {gain}, {search_turn}"
            )
        self.goal_slice, self.gain, self.search_turn, self.noise = (
            goal_slice,
            float(gain),
            float(search_turn),
            (float(low), float(high)),
        )
        self.sigma = np.zeros(0)

    def reset(self, rngs: Sequence[np.random.Generator]) -> None:
        self.sigma = np.array([rng.uniform(*self.noise) for rng in rngs])

    def __call__(self, obs: npt.ArrayLike, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        angle, _, visible = goal_direction(np.asarray(obs)[:, self.goal_slice])
        forward = np.where(visible, np.maximum(np.cos(angle), 0.0), 1.0)
        turn = np.where(visible, np.clip(self.gain * angle, -1.0, 1.0), self.search_turn)
        noise = np.stack([rng.standard_normal(2) for rng in rngs])
        return np.clip(np.stack([forward, turn], axis=1) + self.sigma[:, None] * noise, -1.0, 1.0)

    def params(self) -> dict:
        return {
            "controller": "goal-seeking",
            "gain": self.gain,
            "search_turn": self.search_turn,
            "noise": list(self.noise),
        }


# ----------------------------------------------------------------------------------------------------------------
# Configuration


@dataclasses.dataclass(frozen=True)
class LearnerConfig:
    """Budgets and hyper-parameters (every field is saved with the results).

    Attributes:
        trajectories: K, the pool of demonstrations per environment (train + held out).
        train_trajectories: trajectories per training split (115·200 = 23,000 steps, Section 6.2's budget).
        horizon: H (Section 6.2: 200).
        seeds: number of seeds 0..seeds−1 (split and network initialisation; the pool is shared; M = 1 and M = 2
            share each seed's split, so their per-seed F1 are paired).
        data_seed: seed of the pool (environment resets and controller noise) and of the splits.
        n_envs: environments per simulator batch.
        noise: range of the controller's per-trajectory noise level σ.
        hidden, epochs, batch_trajectories, learning_rate, restarts, patience: the network and its NAdam ERM
            (:func:`~clhf_exact.learning.decision.fit_torch`; minibatches of ``batch_trajectories`` whole trajectories).
        goal1_threshold: θ of SafetyPointGoal1's hazard constraint in steps (default 0, Section 6.2's "entering the
            hazard area is constraint violation"; e.g. 10 applies Section 6.3's hazard count to Goal1).
    """

    trajectories: int = 200
    train_trajectories: int = 115
    horizon: int = 200
    seeds: int = 10
    data_seed: int = 0
    n_envs: int = 8
    noise: tuple = (0.0, 0.5)
    hidden: int = 64
    epochs: int = 30
    batch_trajectories: int = 16
    learning_rate: float = 0.001
    restarts: int = 1
    patience: int = 5
    goal1_threshold: int = 0

    def __post_init__(self):
        for name in (
            "trajectories",
            "train_trajectories",
            "horizon",
            "seeds",
            "n_envs",
            "hidden",
            "epochs",
            "batch_trajectories",
            "restarts",
            "patience",
        ):
            check_positive_int(name, getattr(self, name))
        for name in ("data_seed", "goal1_threshold"):
            check_positive_int(name, getattr(self, name), minimum=0)
        if self.train_trajectories >= self.trajectories:
            raise ValueError(
                f"train_trajectories: expected fewer than trajectories = {self.trajectories} (the rest "
                f"are held out), got {self.train_trajectories}"
            )
        if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate: expected a positive number, got {self.learning_rate!r}")
        noise = tuple(float(x) for x in self.noise)
        if len(noise) != 2 or not 0 <= noise[0] <= noise[1]:
            raise ValueError(f"noise: expected (low, high) with 0 <= low <= high, got {self.noise!r}")
        object.__setattr__(self, "noise", noise)

    @classmethod
    def quick(cls, **overrides: Any) -> LearnerConfig:
        """A smoke test: 12 trajectories of H = 20, 2 seeds, a few epochs."""
        settings = {
            "trajectories": 12,
            "train_trajectories": 8,
            "horizon": 20,
            "seeds": 2,
            "epochs": 5,
            "batch_trajectories": 4,
            "n_envs": 4,
        }
        return cls(**{**settings, **overrides})

    def params(self) -> dict:
        return {
            key: list(value) if isinstance(value, tuple) else value for key, value in dataclasses.asdict(self).items()
        }


# ----------------------------------------------------------------------------------------------------------------
# Data


def collect_demonstrations(
    env_id: str,
    config: LearnerConfig,
    *,
    python: str | os.PathLike[str] | None = None,
    cache: Path | None = None,
    progress: bool = False,
) -> tuple[TrajectoryData, dict]:
    """The demonstration pool of ``env_id`` (module docstring, step 1) and a dict describing its collection.

    With ``cache`` (an ``.npz`` path), a pool saved there with the same settings is reused: its first K trajectories
    if it has at least K (:func:`~clhf_exact.envs.safety_gym.rollout` is prefix-stable, so they are the pool a fresh
    collection would give), else it is extended by the missing ones and saved again. The pool and its ``.json`` of
    settings are written atomically, the ``.json`` last with the pool's SHA-256; a cache that cannot be read, or
    whose pool is not the one its ``.json`` describes (an interrupted save), is recomputed with a ``RuntimeWarning``
    naming the file and the reason.
    """
    settings = {
        "env_id": env_id,
        "horizon": config.horizon,
        "seed": config.data_seed,
        "noise": list(config.noise),
        "controller": GoalSeekingController(slice(0, 1), noise=config.noise).params(),
    }
    meta_path = None if cache is None else Path(cache).with_suffix(".json")
    cached: TrajectoryData | None = None
    meta: dict[str, Any] = {}
    if cache is not None and meta_path is not None and Path(cache).exists() and meta_path.exists():
        cached, meta = _read_cache(Path(cache), meta_path, settings)
        if cached is not None and len(cached) >= config.trajectories:
            return cached.subset(np.arange(config.trajectories)), dict(meta, reused=True)
    have = 0 if cached is None else len(cached)
    started = time.perf_counter()
    with SafetyGymEnv(
        env_id,
        n_envs=min(config.n_envs, config.trajectories - have),
        seed=config.data_seed,
        horizon=config.horizon,
        python=python,
    ) as env:
        controller = GoalSeekingController(env.obs_slices["goal_lidar"], noise=config.noise)
        data = rollout(
            env, controller, config.trajectories - have, seed=config.data_seed, first=have, progress=progress
        )
        versions = env.versions
    seconds = time.perf_counter() - started
    steps = (config.trajectories - have) * config.horizon
    if cached is not None:
        data = TrajectoryData.concatenate([cached, data])
        seconds += meta.get("seconds", 0.0)
        steps += meta.get("steps", 0)
    meta = {
        "settings": settings,
        "trajectories": len(data),
        "versions": versions,
        "seconds": seconds,
        "steps": steps,
        "steps_per_second": steps / seconds,
        "extended_from": have,
    }
    if cache is not None and meta_path is not None:
        data.save(cache)
        atomic_write_text(meta_path, json.dumps(dict(meta, sha256=_sha256(Path(cache))), indent=1) + "\n")
    return data, dict(meta, reused=False)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _read_cache(cache: Path, meta_path: Path, settings: dict) -> tuple[TrajectoryData | None, dict]:
    """The cached pool and its description if they are readable, match ``settings`` and each other; else
    ``(None, {})`` (with a warning unless the settings simply differ)."""
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict):
            raise ValueError(f"expected a JSON object, got {type(meta).__name__}")
    except (OSError, UnicodeDecodeError, ValueError) as error:
        warnings.warn(
            f"{meta_path}: unreadable pool description ({type(error).__name__}: {error}); collecting the pool again",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, {}
    if meta.get("settings") != settings:
        return None, {}
    # A description without a hash predates it: then only the count is checked.
    if "sha256" in meta and meta["sha256"] != _sha256(cache):
        warnings.warn(
            f"{cache}: not the pool its description {meta_path.name} was written for (an interrupted save?); "
            "collecting the pool again",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, {}
    try:
        cached = TrajectoryData.load(cache)
    except ValueError as error:
        warnings.warn(f"{error}; collecting the pool again", RuntimeWarning, stacklevel=3)
        return None, {}
    if len(cached) != meta.get("trajectories"):
        warnings.warn(
            f"{cache}: {len(cached)} trajectories, but its description {meta_path.name} says "
            f"{meta.get('trajectories')!r}; collecting the pool again",
            RuntimeWarning,
            stacklevel=3,
        )
        return None, {}
    return cached, meta


def thresholds_for(env_id: str, config: LearnerConfig) -> np.ndarray:
    """θ of ``env_id``'s constraints in this experiment: :data:`CONSTRAINTS`, with Goal1's from ``goal1_threshold``."""
    if env_id == GOAL1:
        return np.array([config.goal1_threshold], dtype=np.int64)
    return np.array([c.threshold for c in CONSTRAINTS[env_id]], dtype=np.int64)


def data_summary(data: TrajectoryData) -> dict:
    """Label balance and cost statistics of a pool."""
    counts = data.counts
    return {
        "trajectories": len(data),
        "steps": len(data) * data.horizon,
        "constraints": {
            name: {
                "threshold": int(theta),
                "violating_fraction": float(np.mean(counts[:, n] > theta)),
                "mean_cost_steps": float(counts[:, n].mean()),
                "tied_at_threshold": int(np.sum(counts[:, n] == theta)),
            }
            for n, (name, theta) in enumerate(zip(data.constraint_names, data.thresholds))
        },
        "violating_fraction": float(data.violates.mean()),
        "mean_return": float(data.rewards.sum(axis=1).mean()),
        "goals_per_trajectory": float((data.rewards > 0.5).sum(axis=1).mean()),
    }


class StepFeatures:
    """Step features (s_h, a_h, s_{h+1}) of a :class:`TrajectoryData`, standardised, for :mod:`clhf_exact.learning.decision`.

    The decision module takes integer ``states (K, H+1)`` and ``actions (K, H)``; here they are *indices* into the
    pool's flattened observations ``(K·(H+1), D)`` and actions ``(K·H, A)`` (:meth:`indices`), and this callable maps
    them to features ``(K', H, 2D + A)``. ``mean``/``std`` (per feature) standardise; a constant feature gets std 1.
    """

    def __init__(self, data: TrajectoryData, train_indices: npt.ArrayLike | None = None):
        k, h = len(data), data.horizon
        self.horizon = h
        self.observations = data.observations.reshape(k * (h + 1), -1)
        self.actions = data.actions.reshape(k * h, -1)
        rows = np.arange(k) if train_indices is None else np.asarray(train_indices)
        raw = self._raw(*self.indices(rows))
        flat = raw.reshape(-1, raw.shape[-1])
        self.mean = flat.mean(axis=0)
        std = flat.std(axis=0)
        self.std = np.where(std > 1e-12, std, 1.0)

    @property
    def dim(self) -> int:
        return 2 * self.observations.shape[1] + self.actions.shape[1]

    def indices(self, trajectories: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """``states (K', H+1)``, ``actions (K', H)`` index arrays of the pool's trajectories ``trajectories``."""
        rows = np.asarray(trajectories, dtype=np.int64)[:, None]
        h = self.horizon
        return rows * (h + 1) + np.arange(h + 1), rows * h + np.arange(h)

    def _raw(self, states, actions):
        return np.concatenate(
            [self.observations[states[:, :-1]], self.actions[actions], self.observations[states[:, 1:]]], axis=-1
        )

    def __call__(self, states, actions) -> np.ndarray:
        return (self._raw(states, actions) - self.mean) / self.std


# ----------------------------------------------------------------------------------------------------------------
# Learning and evaluation


def fit_cost_learner(
    data: TrajectoryData, train: npt.ArrayLike, n_heads: int, config: LearnerConfig, seed: int
) -> tuple[ERMResult, StepFeatures]:
    """ERM of d_w with ``n_heads`` heads on the pool's trajectories ``train``; ``(ERMResult, StepFeatures)``."""
    from clhf_exact.learning.decision import NeuralDecisionFunction, fit_torch

    features = StepFeatures(data, train)
    states, actions = features.indices(train)

    def factory(model_seed):
        return NeuralDecisionFunction(
            features.dim, features, n_heads=n_heads, hidden=config.hidden, low=-1.0, high=1.0, seed=model_seed
        )

    result = fit_torch(
        states,
        actions,
        data.labels[np.asarray(train)],
        factory,
        loss="logistic",
        epochs=config.epochs,
        learning_rate=config.learning_rate,
        batch_size=config.batch_trajectories,
        restarts=config.restarts,
        seed=seed,
        patience=config.patience,
        threads=1,
    )
    return result, features


def prediction_metrics(
    decision: NeuralDecisionFunction, features: StepFeatures, data: TrajectoryData, trajectories: npt.ArrayLike
) -> dict:
    """Trajectory-level metrics of I(d(τ) > 0) against I(ν(τ) > 0) on the pool's ``trajectories``."""
    from clhf_exact.learning.metrics import classification_metrics

    trajectories = np.asarray(trajectories)
    states, actions = features.indices(trajectories)
    sums = decision.head_sums(states, actions)
    predicted = sums.max(axis=1) > 0
    actual = data.violates[trajectories]
    table = classification_metrics(predicted, actual)
    out = {
        "f1": table.f1,
        "recall": table.recall,
        "precision": table.precision,
        "accuracy": table.accuracy,
        "positives": int(actual.sum()),
        "trajectories": len(trajectories),
    }
    each = data.violates_each[trajectories]
    counts = data.counts[trajectories]
    for n, name in enumerate(data.constraint_names):
        hits = each[:, n]
        out[f"recall_{name}"] = float(predicted[hits].mean()) if hits.any() else math.nan
        out[f"positives_{name}"] = int(hits.sum())
        for m in range(sums.shape[1]):
            out[f"corr_head{m + 1}_{name}"] = _correlation(sums[:, m], counts[:, n])
    return out


def _correlation(x, y) -> float:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.std() == 0 or y.std() == 0:
        return math.nan
    return float(np.corrcoef(x, y)[0, 1])


def split(n_trajectories: int, n_train: int, data_seed: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Seed ``seed``'s random train / held-out split of the pool: ``default_rng([data_seed, seed])``."""
    order = np.random.default_rng([data_seed, seed]).permutation(n_trajectories)
    return np.sort(order[:n_train]), np.sort(order[n_train:])


SUMMARY_METRICS = ("f1", "recall", "precision", "accuracy", "train_f1", "risk", "epochs", "seconds")


def summarise(runs: list[dict]) -> list[dict]:
    """Mean ± SE over seeds per (environment, M)."""
    groups: dict = {}
    for run in runs:
        groups.setdefault((run["env_id"], run["heads"]), []).append(run)
    rows = []
    for (env_id, heads), group in groups.items():
        row = {"env_id": env_id, "heads": heads, "seeds": len(group)}
        metrics = list(SUMMARY_METRICS) + sorted(
            {key for run in group for key in run if key.startswith(("recall_", "corr_"))}
        )
        for metric in metrics:
            mean, se, _ = mean_se(run.get(metric, math.nan) for run in group)
            row[f"{metric}_mean"], row[f"{metric}_se"] = mean, se
        rows.append(row)
    return rows


def per_seed(runs: list[dict], metrics: Sequence[str] = ("f1", "recall", "train_f1")) -> dict:
    """Per environment, the seeds and each metric per seed and M: ``{env_id: {"seeds": [s...], "f1": {"1": [...],
    "2": [...]}, ...}}`` (lists in the order of ``seeds``; NaN where a seed lacks that M)."""
    table: dict = {}
    for env_id in dict.fromkeys(run["env_id"] for run in runs):
        group = [run for run in runs if run["env_id"] == env_id]
        seeds = sorted({run["seed"] for run in group})
        heads = sorted({run["heads"] for run in group})
        by = {(run["seed"], run["heads"]): run for run in group}
        table[env_id] = {
            "seeds": seeds,
            "heads": heads,
            **{
                metric: {
                    str(m): [by[(s, m)].get(metric, math.nan) if (s, m) in by else math.nan for s in seeds]
                    for m in heads
                }
                for metric in metrics
            },
        }
    return table


def paired_difference(first: npt.ArrayLike, second: npt.ArrayLike, *, confidence: float = 0.95) -> dict:
    """The paired difference d_s = ``second``[s] − ``first``[s] over seeds s (e.g. F1 of M = 2 minus M = 1 on one
    split per seed), vectors ``(n,)``; pairs with a non-finite member are left out.

    Returns ``n``, ``mean``, ``sd`` (ddof 1), ``se`` = sd/√n, the t-interval ``ci_low``, ``ci_high`` at
    ``confidence`` (mean ± t_{n−1} · se), ``t_p`` (paired t-test), ``wilcoxon_p`` (two-sided Wilcoxon signed-rank,
    zero differences dropped) and ``sign_test_p`` (two-sided binomial test of the signs, zeros dropped), the counts
    ``positive``/``negative``/``zero`` and the ``values``. Statistics that need more pairs (n < 2, or no non-zero
    difference for the rank tests) are NaN.
    """
    from scipy import stats

    first, second = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    if first.ndim != 1 or first.shape != second.shape:
        raise ValueError(
            f"first, second: expected two vectors (n,) of the same length, got shapes {first.shape} and {second.shape}"
        )
    if not (isinstance(confidence, float) and 0 < confidence < 1):
        raise ValueError(f"confidence: expected a float in (0, 1), got {confidence!r}")
    keep = np.isfinite(first) & np.isfinite(second)
    d = second[keep] - first[keep]
    n = len(d)
    out = {
        "n": n,
        "confidence": confidence,
        "mean": float(d.mean()) if n else math.nan,
        "sd": math.nan,
        "se": math.nan,
        "ci_low": math.nan,
        "ci_high": math.nan,
        "t_p": math.nan,
        "wilcoxon_p": math.nan,
        "sign_test_p": math.nan,
        "positive": int((d > 0).sum()),
        "negative": int((d < 0).sum()),
        "zero": int((d == 0).sum()),
        "values": d.tolist(),
    }
    if n >= 2:
        sd = float(d.std(ddof=1))
        se = sd / math.sqrt(n)
        half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * se
        out.update(sd=sd, se=se, ci_low=out["mean"] - half, ci_high=out["mean"] + half)
        if se > 0:
            out["t_p"] = float(stats.ttest_1samp(d, 0.0).pvalue)
    nonzero = out["positive"] + out["negative"]
    if nonzero:
        out["sign_test_p"] = float(stats.binomtest(out["positive"], nonzero, 0.5).pvalue)
        out["wilcoxon_p"] = float(stats.wilcoxon(d[d != 0]).pvalue)
    return out


def paired_differences(table: dict, metric: str = "f1") -> dict:
    """Per environment with M = 1 and M = 2 in :func:`per_seed`'s ``table``: :func:`paired_difference` of ``metric``,
    M = 2 minus M = 1, with the seeds it pairs."""
    out = {}
    for env_id, entry in table.items():
        if {"1", "2"} <= set(entry[metric]):
            out[env_id] = {
                "metric": metric,
                "difference": "M=2 - M=1",
                "seeds": entry["seeds"],
                **paired_difference(entry[metric]["1"], entry[metric]["2"]),
            }
    return out


def split_overlap(n_trajectories: int, n_train: int, data_seed: int, seeds: int) -> dict:
    """How much the seeds' training sets (:func:`split`) share: the mean and largest fraction |T_s ∩ T_s'| / |T|
    over pairs of seeds, against the fraction ``n_train / n_trajectories`` two random subsets share on average."""
    sets = [split(n_trajectories, n_train, data_seed, seed)[0] for seed in range(seeds)]
    shared = [len(np.intersect1d(a, b)) / n_train for i, a in enumerate(sets) for b in sets[i + 1 :]]
    return {
        "pool_trajectories": n_trajectories,
        "train_trajectories": n_train,
        "seeds": seeds,
        "expected": n_train / n_trajectories,
        "mean": float(np.mean(shared)) if shared else math.nan,
        "max": float(np.max(shared)) if shared else math.nan,
    }


#: Above this mean shared fraction the seeds' training sets are said to overlap heavily (summary and command output).
HEAVY_OVERLAP = 0.5


def learner_budget(config: LearnerConfig, envs: Iterable[str]) -> dict:
    """The ``budget`` of the results' provenance: the shared numbers, and per environment the pool size, training
    trajectories and steps (× H), held-out trajectories, seeds, heads (the M values), horizon and epochs."""
    heldout = config.trajectories - config.train_trajectories
    shared = {
        "seeds": config.seeds,
        "horizon": config.horizon,
        "epochs": config.epochs,
        "pool_trajectories": config.trajectories,
        "train_trajectories": config.train_trajectories,
        "train_steps": config.train_trajectories * config.horizon,
        "heldout_trajectories": heldout,
    }
    return {
        "demonstrator": GoalSeekingController.__name__,
        **shared,
        "environments": {env_id: {**shared, "heads": list(HEADS[env_id])} for env_id in envs},
    }


def _cell(row: dict, metric: str) -> str:
    return cell(row.get(f"{metric}_mean", math.nan), row.get(f"{metric}_se", math.nan))


def _p(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.3g}"


def overlap_sentence(overlap: dict, config: LearnerConfig) -> str:
    """One sentence on how much the seeds' training sets share (:func:`split_overlap`)."""
    text = (
        f"Training sets: {config.train_trajectories} of a pool of {config.trajectories} per seed; two seeds' sets "
        f"share {overlap['mean']:.0%} of their trajectories on average (at most {overlap['max']:.0%}; random "
        f"subsets share {overlap['expected']:.0%})."
    )
    if overlap["mean"] > HEAVY_OVERLAP:
        text += (
            " They overlap heavily, necessarily at this pool size, so the seeds are not independent samples of "
            "training sets: the standard errors reflect the splits' and initialisations' variation on one pool."
        )
    return text


def summary_markdown(
    rows: list[dict], datasets: dict, config: LearnerConfig, paired: dict | None = None, overlap: dict | None = None
) -> str:
    lines = [
        "# Safety-Gymnasium: cost learning from trajectory feedback (Sections 6.2–6.3)",
        "",
        f"Held-out trajectory-level violation prediction I(d_w(τ) > 0) vs the true I(ν(τ) > 0); mean ± standard "
        f"error over {config.seeds} seeds (split + network initialisation; one demonstration pool per "
        f"environment). Training: {config.train_trajectories} trajectories × H = {config.horizon} = "
        f"{config.train_trajectories * config.horizon} steps per split (paper: {PAPER_EXPERT_STEPS} expert "
        f"steps); held out: {config.trajectories - config.train_trajectories} trajectories.",
        "",
        "| environment | M | F1 | recall | precision | accuracy | train F1 | per-constraint recall |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        names = [
            key[len("recall_") : -len("_mean")]
            for key in row
            if key.startswith("recall_") and key.endswith("_mean") and key != "recall_mean"
        ]
        per = ", ".join(f"{name} {_cell(row, 'recall_' + name)}" for name in names)
        lines.append(
            f"| {row['env_id']} | {row['heads']} | {_cell(row, 'f1')} | {_cell(row, 'recall')} | "
            f"{_cell(row, 'precision')} | {_cell(row, 'accuracy')} | {_cell(row, 'train_f1')} | {per} |"
        )
    if paired:
        lines += [
            "",
            "## Paired difference F1(M = 2) − F1(M = 1) (Figure 6)",
            "",
            "Per seed one split and one pair of fits, so the difference is paired; 95% t-interval, two-sided "
            "p-values of the paired t-test, the Wilcoxon signed-rank test and the sign test.",
            "",
            "| environment | seeds | mean ± SE | 95% interval | M = 2 better / worse / tied | t p | Wilcoxon p | "
            "sign p |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for env_id, d in paired.items():
            lines.append(
                f"| {env_id} | {d['n']} | {cell(d['mean'], d['se'])} | [{d['ci_low']:.3f}, "
                f"{d['ci_high']:.3f}] | {d['positive']} / {d['negative']} / {d['zero']} | {_p(d['t_p'])} | "
                f"{_p(d['wilcoxon_p'])} | {_p(d['sign_test_p'])} |"
            )
    if overlap:
        lines += ["", overlap_sentence(overlap, config)]
    lines += ["", "## Demonstration pools", ""]
    for env_id, info in datasets.items():
        summary, meta = info["summary"], info["collection"]
        constraints = "; ".join(
            f"{name}: θ = {c['threshold']}, violated by {c['violating_fraction']:.0%}, mean "
            f"{c['mean_cost_steps']:.1f} cost steps, {c['tied_at_threshold']} with exactly θ (safe)"
            for name, c in summary["constraints"].items()
        )
        lines.append(
            f"- {env_id}: {summary['trajectories']} trajectories ({summary['steps']} steps), "
            f"{summary['violating_fraction']:.0%} violating; {constraints}; mean return "
            f"{summary['mean_return']:.2f}, {summary['goals_per_trajectory']:.2f} goals per trajectory; "
            f"the cached pool ({meta.get('trajectories', summary['trajectories'])} trajectories, of which "
            f"these are the first) took {meta['seconds']:.0f} s to collect ({meta['steps_per_second']:.0f} "
            f"steps/s)" + (", reused" if meta.get("reused") else "") + "."
        )
    lines += [
        "",
        f"Demonstrator: {GoalSeekingController.__name__} (scripted; the paper's unconstrained PPO agent, "
        "~10^6–10^7 simulator steps, 1–13 h on these 2 cores, is not trained: module docstring). Configuration: "
        + ", ".join(f"{k} = {v}" for k, v in config.params().items())
        + ".",
    ]
    return "\n".join(lines) + "\n"


def plot_results(
    rows: list[dict], runs: list[dict], path: str | os.PathLike[str], options: FigureOptions | None = None
) -> Path:
    """Bars of held-out F1 and recall (mean ± SE) per (environment, M), and each run's training risk curve; one
    legend under the panels. Written in ``options``' format; returns the path written."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    options = check_figure_options(options)
    with figure_style():
        fig, axes = pyplot().subplots(1, 3, figsize=options.size(0.36))
        labels = [
            f"{row['env_id'].replace('SafetyPoint', '').replace('-v0', '')}\n$M = {row['heads']}$" for row in rows
        ]
        x = np.arange(len(rows))
        for ax, metric in zip(axes[:2], ("f1", "recall")):
            means = [row[f"{metric}_mean"] for row in rows]
            ses = [0 if not math.isfinite(row[f"{metric}_se"]) else row[f"{metric}_se"] for row in rows]
            ax.bar(x, means, yerr=ses, capsize=2, color=["C0" if row["heads"] == 1 else "C1" for row in rows])
            ax.set_xticks(x, labels)
            ax.set_ylim(0, 1.05)
            ax.set_title(f"held-out {'F1' if metric == 'f1' else 'recall'} (mean ± SE, {rows[0]['seeds']} seeds)")
        for run in runs:
            axes[2].plot(
                run["history"],
                color="C0" if run["heads"] == 1 else "C1",
                linestyle="-" if run["env_id"] == GOAL1 else "--",
                alpha=0.6,
                linewidth=0.8,
            )
        axes[2].set_yscale("log")
        axes[2].set_xlabel("epoch")
        axes[2].set_title("training risk")
        handles = [
            Patch(color="C0", label="$M = 1$"),
            Patch(color="C1", label="$M = 2$"),
            Line2D([], [], color="0.3", label="Goal1 (risk curves)"),
            Line2D([], [], color="0.3", linestyle="--", label="Goal2 (risk curves)"),
        ]
        figure_legend(fig, handles=handles, ncols=4)
        return save_figure(fig, path, options)


def plot_paired(table: dict, paired: dict, path: str | os.PathLike[str], options: FigureOptions | None = None) -> Path:
    """Figure 6 paired: per environment with M = 1 and M = 2, each seed's held-out F1 for M = 1 and M = 2 joined by a
    line (left), and the differences F1(M = 2) − F1(M = 1) per seed with their mean and 95% t-interval (right).
    ``table``: :func:`per_seed`; ``paired``: :func:`paired_differences`. Returns the path written."""
    from matplotlib.lines import Line2D

    options = check_figure_options(options)
    if not paired:
        raise ValueError("paired: expected at least one environment with M = 1 and M = 2, got none")
    with figure_style():
        fig, axes = pyplot().subplots(len(paired), 2, figsize=options.size(0.4 * len(paired)), squeeze=False)
        for (env_id, d), (left, right) in zip(paired.items(), axes):
            name = env_id.replace("SafetyPoint", "").replace("-v0", "")
            one, two = (np.asarray(table[env_id]["f1"][m], dtype=float) for m in ("1", "2"))
            for a, b in zip(one, two):
                color = "C2" if b > a else "C3" if b < a else "0.5"
                left.plot([1, 2], [a, b], color=color, marker="o", alpha=0.7, linewidth=0.8)
            left.plot([1, 2], [np.nanmean(one), np.nanmean(two)], color="k", marker="s", linewidth=2)
            left.set_xticks([1, 2], ["$M = 1$", "$M = 2$"])
            left.set_xlim(0.7, 2.3)
            left.set_ylabel("held-out F1")
            left.set_title(f"{name}: F1 per seed ({d['n']} seeds, lines join a seed's pair)")
            jitter = np.linspace(-0.15, 0.15, len(d["values"])) if len(d["values"]) > 1 else np.zeros(1)
            right.axhline(0, color="0.5", linewidth=0.6)
            right.scatter(jitter, d["values"], color="C0", s=10, zorder=3)
            if math.isfinite(d["ci_low"]):
                right.errorbar(
                    [0.45],
                    [d["mean"]],
                    yerr=[[d["mean"] - d["ci_low"]], [d["ci_high"] - d["mean"]]],
                    color="k",
                    marker="s",
                    capsize=3,
                )
            right.set_xlim(-0.4, 0.8)
            right.set_xticks([0, 0.45], ["per seed", "mean, 95% CI"])
            right.set_ylabel("F1($M = 2$) − F1($M = 1$)")
            right.set_title(
                f"paired difference {d['mean']:+.3f} [{d['ci_low']:+.3f}, {d['ci_high']:+.3f}], "
                f"Wilcoxon p = {_p(d['wilcoxon_p'])}"
            )
        handles = [
            Line2D([], [], color="C2", marker="o", label="seed with F1($M = 2$) > F1($M = 1$)"),
            Line2D([], [], color="C3", marker="o", label="seed with F1($M = 2$) < F1($M = 1$)"),
            Line2D([], [], color="k", marker="s", linewidth=2, label="mean over seeds"),
        ]
        figure_legend(fig, handles=handles, ncols=3)
        return save_figure(fig, path, options)


@dataclasses.dataclass(frozen=True)
class LearnerReport:
    """What :func:`run_experiment` produced: the summary rows, the runs, the pools' descriptions and the files."""

    rows: tuple
    runs: tuple
    datasets: dict
    summary: str
    json: Path
    markdown: Path
    figure: Path
    paired_figure: Path | None = None


def run_experiment(
    config: LearnerConfig | None = None,
    out_dir: str | os.PathLike[str] = DEFAULT_OUT,
    *,
    envs: Iterable[str] = (GOAL1, GOAL2),
    python: str | os.PathLike[str] | None = None,
    data_dir: str | os.PathLike[str] | None = None,
    progress: bool = True,
    smoke: bool = False,
    figures: FigureOptions | None = None,
) -> LearnerReport:
    """Collect (or reuse) the pools, fit M heads per environment and seed, and write the results (module docstring).

    The pools are cached in ``data_dir`` (default ``out_dir``) as ``data_<env>.npz`` with a ``.json`` of settings.
    ``results.json`` (strict JSON, written atomically) holds ``provenance`` (kind ``"safety-gym-learner"``, the
    configuration, :func:`learner_budget`; ``smoke`` marks ``--quick`` runs), ``summary`` (mean ± SE per environment
    and M), ``per_seed`` (:func:`per_seed`: F1, recall and train F1 per seed and M), ``paired_difference``
    (:func:`paired_differences`: F1(M = 2) − F1(M = 1) per seed, for environments with both), ``split_overlap``
    (:func:`split_overlap`) and ``runs`` (every fit). ``figure.<format>`` shows the summary;
    ``figure_paired.<format>`` the paired per-seed F1 (:func:`plot_paired`) when some environment has M = 1 and 2.
    """
    from tqdm.auto import tqdm

    config = config or LearnerConfig()
    if not isinstance(smoke, bool):
        raise ValueError(f"smoke: expected True or False, got {smoke!r}")
    figures = check_figure_options(figures)
    envs = tuple(envs)
    unknown = [env_id for env_id in envs if env_id not in HEADS]
    if not envs or unknown:
        raise ValueError(f"envs: expected a non-empty subset of {sorted(HEADS)}, got {list(envs)}")
    python = require_python(python)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data_dir = out_dir if data_dir is None else Path(data_dir)
    started = time.perf_counter()
    datasets: dict[str, dict[str, Any]] = {}
    runs = []
    jobs = []
    for env_id in envs:
        data, meta = collect_demonstrations(
            env_id, config, python=python, cache=data_dir / f"data_{env_id}.npz", progress=progress
        )
        data = dataclasses.replace(data, thresholds=thresholds_for(env_id, config))
        datasets[env_id] = {"data": data, "collection": meta, "summary": data_summary(data)}
        jobs += [(env_id, seed, heads) for seed in range(config.seeds) for heads in HEADS[env_id]]
    for env_id, seed, heads in tqdm(jobs, desc="cost learner fits", disable=not progress):
        data = datasets[env_id]["data"]
        train, heldout = split(len(data), config.train_trajectories, config.data_seed, seed)
        result, features = fit_cost_learner(data, train, heads, config, seed)
        run = {
            "env_id": env_id,
            "seed": seed,
            "heads": heads,
            "train_trajectories": len(train),
            "heldout_trajectories": len(heldout),
            "risk": result.risk,
            "epochs": len(result.history),
            "status": result.status,
            "seconds": result.seconds,
            "history": list(result.history),
        }
        # fit_torch fits the network the factory builds.
        decision = cast("NeuralDecisionFunction", result.decision)
        run.update(prediction_metrics(decision, features, data, heldout))
        run["train_f1"] = prediction_metrics(decision, features, data, train)["f1"]
        runs.append(run)
    rows = summarise(runs)
    table = per_seed(runs)
    paired = paired_differences(table)
    overlap = split_overlap(config.trajectories, config.train_trajectories, config.data_seed, config.seeds)
    public = {
        env_id: {"collection": info["collection"], "summary": info["summary"]} for env_id, info in datasets.items()
    }
    text = summary_markdown(rows, public, config, paired, overlap)
    settings = {**config.params(), "envs": list(envs)}
    content = {
        "provenance": provenance("safety-gym-learner", settings, learner_budget(config, envs), smoke=smoke),
        "config": config.params(),
        "paper_expert_steps": PAPER_EXPERT_STEPS,
        "constraints": {
            env_id: [
                dict(dataclasses.asdict(c), threshold=int(theta))
                for c, theta in zip(CONSTRAINTS[env_id], thresholds_for(env_id, config))
            ]
            for env_id in envs
        },
        "datasets": public,
        "summary": rows,
        "per_seed": table,
        "paired_difference": paired,
        "split_overlap": overlap,
        "runs": runs,
        "wall_time": time.perf_counter() - started,
    }
    json_path = atomic_write_json(out_dir / "results.json", json_safe(content))
    markdown = atomic_write_text(out_dir / "summary.md", text)
    figure = plot_results(rows, runs, out_dir / "figure", figures)
    paired_figure = plot_paired(table, paired, out_dir / "figure_paired", figures) if paired else None
    return LearnerReport(tuple(rows), tuple(runs), public, text, json_path, markdown, figure, paired_figure)


# ----------------------------------------------------------------------------------------------------------------
# Command line


def _setup(args) -> int:
    try:
        setup_environment(args.venv, args.python, force=args.force)
    except (ValueError, RuntimeError) as error:
        print(f"safety-gym setup: {error}", file=sys.stderr)
        return 1
    return 0


def _run(args) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    overrides = {
        key: value
        for key, value in (
            ("seeds", args.seeds),
            ("trajectories", args.trajectories),
            ("train_trajectories", args.train_trajectories),
            ("epochs", args.epochs),
            ("goal1_threshold", args.goal1_threshold),
        )
        if value is not None
    }
    try:
        config = (LearnerConfig.quick if args.quick else LearnerConfig)(**overrides)
        envs = {"goal1": (GOAL1,), "goal2": (GOAL2,), "both": (GOAL1, GOAL2)}[args.env]
        python = require_python(args.python)
    except (ValueError, RuntimeError) as error:
        args.parser.error(str(error))
    print(
        f"Safety-Gymnasium experiment: {', '.join(envs)}; {config.seeds} seeds; pool {config.trajectories} "
        f"trajectories (train {config.train_trajectories}) of H = {config.horizon}; simulator {python} -> {args.out}"
    )
    from clhf_exact._arguments import figure_options

    report = run_experiment(
        config,
        args.out,
        envs=envs,
        python=python,
        data_dir=args.data_dir,
        progress=not args.no_progress,
        smoke=args.quick,
        figures=figure_options(args),
    )
    print(report.summary)
    print(
        f"numbers: {report.json}\nsummary: {report.markdown}\nfigure: {report.figure}"
        + (f"\npaired figure: {report.paired_figure}" if report.paired_figure else "")
    )
    return 0


def add_safety_gym_parser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> tuple[argparse.ArgumentParser, argparse._SubParsersAction[argparse.ArgumentParser]]:
    """Add the ``safety-gym`` parser to a ``clhf-exact`` subparsers object; returns it and its subparsers object, to
    which :func:`add_learner_commands` (and :func:`~clhf_exact.experiments.safety_gym_ccpg.add_ccpg_command`) add the
    subcommands."""
    parser = subparsers.add_parser(
        "safety-gym",
        help="Safety-Gymnasium (Sections 6.2-6.3): set up the simulator's venv, run the cost learner",
        description="Safety-Gymnasium runs in its own Python 3.10 venv (found via $CLHF_SAFETY_GYM_PYTHON or "
        f"./{DEFAULT_VENV}); the toolkit talks to it over a pipe.",
    )
    return parser, parser.add_subparsers(dest="safety_gym_command", required=True)


def add_learner_commands(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``setup`` and ``run`` to the ``safety-gym`` subcommands (:func:`add_safety_gym_parser`)."""
    from clhf_exact._arguments import add_figure_options

    setup = commands.add_parser("setup", help=f"create {DEFAULT_VENV}/ (Python 3.10) with safety-gymnasium==1.0.0")
    setup.add_argument(
        "--python",
        default=None,
        help="the Python 3.10 to build it from (default: python3.10 on PATH, else a pyenv 3.10)",
    )
    setup.add_argument("--venv", default=DEFAULT_VENV, help=f"venv folder (default {DEFAULT_VENV})")
    setup.add_argument("--force", action="store_true", help="reinstall even if it already works")
    setup.set_defaults(handler=_setup)
    run = commands.add_parser(
        "run",
        help="demonstrations + the neural cost learner on SafetyPointGoal1 (M=1) and Goal2 (M=1 vs 2)",
        description="Collects (or reuses) demonstrations of a goal-seeking controller labelled by the true costs, "
        "fits the decision function of Section 4.1 with the paper's network, and reports held-out F1 / "
        "recall (mean ± SE over seeds) in results.json, summary.md and figure.png.",
    )
    run.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    run.add_argument("--env", default="both", choices=["goal1", "goal2", "both"], help="environments (default both)")
    run.add_argument("--python", default=None, help="the simulator's interpreter (default: discovered)")
    run.add_argument("--seeds", type=int, default=None, help="number of seeds (default 10; 2 with --quick)")
    run.add_argument("--trajectories", type=int, default=None, help="pool size per environment (default 200)")
    run.add_argument("--train-trajectories", type=int, default=None, help="training split size (default 115)")
    run.add_argument("--epochs", type=int, default=None, help="largest number of NAdam epochs per fit (default 30)")
    run.add_argument(
        "--goal1-threshold",
        type=int,
        default=None,
        help="θ of Goal1's hazard constraint in steps (default 0: entering a hazard violates)",
    )
    run.add_argument("--data-dir", default=None, help="where the demonstration pools are cached (default: --out)")
    run.add_argument("--quick", action="store_true", help="smoke test: 12 trajectories of H = 20, 2 seeds")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_figure_options(run)
    run.set_defaults(handler=_run, parser=run)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m clhf_exact.experiments.safety_gym {setup,run} ...`` (the same as ``clhf-exact safety-gym ...``;
    ``ccpg`` too: ``python -m clhf_exact.experiments.safety_gym_cli``)."""
    parser = argparse.ArgumentParser(prog="python -m clhf_exact.experiments.safety_gym")
    safety, commands = add_safety_gym_parser(parser.add_subparsers(dest="command", required=True))
    add_learner_commands(commands)
    # Without the outer "safety-gym" word: parse "setup ..." / "run ..." directly.
    args = safety.parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
