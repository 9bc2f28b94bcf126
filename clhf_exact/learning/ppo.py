"""The policy-step machinery of CCPG with PPO, shared by the discrete :func:`clhf_exact.learning.ccpg.ccpg` and the
Safety-Gymnasium CCPG (:func:`clhf_exact.experiments.safety_gym_ccpg.train_ccpg`).

- :func:`generalised_advantages`: GAE with γ = 1 on the Lagrangian reward (Algorithm 1's undiscounted R_h);
- :func:`normalised_advantages`: the positive rescaling of line 15's direction;
- :func:`ppo_update`: PPO's clipped-surrogate policy step over shuffled minibatches (the paper ran CCPG with PPO).

Shapes: K episodes, H steps, M = K·H (episode, h) pairs, flattened episode-major.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the callers pass the torch module in: importing it here would cost seconds at import
    import torch


def generalised_advantages(rewards: np.ndarray, values: np.ndarray, terminal: np.ndarray, gae: float) -> np.ndarray:
    """GAE with γ = 1: A_h = Σ_{l ≥ h} gae^{l−h} (r_l + V_{l+1} − V_l), with V_H = ``terminal``.

    Shapes: ``rewards`` and ``values`` ``(K, H)``, ``terminal`` ``(K,)``; returns ``(K, H)``. With gae = 1 the
    sum telescopes to the sampled return-to-go plus ``terminal`` minus V_h.
    """
    next_values = np.concatenate([values[:, 1:], terminal[:, None]], axis=1)
    errors = rewards + next_values - values
    advantages = np.empty_like(errors)
    running = np.zeros(len(errors))
    for h in range(errors.shape[1] - 1, -1, -1):
        running = errors[:, h] + gae * running
        advantages[:, h] = running
    return advantages


def normalised_advantages(estimate: np.ndarray) -> np.ndarray:
    """Advantages divided by their batch standard deviation (+1e-8), ``(M,)`` → ``(M,)``: a positive rescaling that
    keeps the direction of line 15 and makes the step size independent of the returns and of λ."""
    return estimate / (estimate.std() + 1e-8)


def ppo_update(
    torch: ModuleType,
    policy_terms: Callable[..., tuple[torch.Tensor, torch.Tensor]],
    old_log_probs: torch.Tensor,
    advantages: torch.Tensor,
    optimiser: torch.optim.Optimizer,
    rng: np.random.Generator,
    *,
    epochs: int,
    minibatches: int,
    clip: float,
    entropy: float,
    after_step: Callable[..., object] | None = None,
) -> None:
    """PPO's clipped-surrogate policy step (line 15 as the paper ran it), shared by the discrete
    :func:`~clhf_exact.learning.ccpg.ccpg` and the Safety-Gymnasium CCPG (:func:`clhf_exact.experiments.safety_gym_ccpg.train_ccpg`).

    ``epochs`` passes; each shuffles the M (episode, h) pairs with ``rng.permutation(M)`` and splits them into
    ``min(minibatches, M)`` minibatches; per minibatch ``rows`` (a torch index tensor) it takes one ``optimiser`` step
    on −mean(min(ρ A, clip(ρ, 1 − clip, 1 + clip) A)) − entropy · H̄, with ρ = exp(ln π − ln π_old), where
    ``policy_terms(rows)`` returns (ln π of the taken actions ``(m,)``, the mean entropy H̄, a scalar tensor), then
    calls ``after_step(rows)`` if given (e.g. a critic step on the same minibatch).

    Args:
        torch: the torch module.
        policy_terms: ``rows -> (log_probs, mean_entropy)`` under the current policy.
        old_log_probs: ln π_old of the taken actions ``(M,)`` (no gradient).
        advantages: ``(M,)`` float tensor.
        optimiser: the policy's optimiser.
        rng: the shuffles' generator.
    """
    n_pairs = len(advantages)
    for _ in range(epochs):
        for chunk in np.array_split(rng.permutation(n_pairs), min(minibatches, n_pairs)):
            rows = torch.from_numpy(chunk)
            log_probs, mean_entropy = policy_terms(rows)
            ratio = torch.exp(log_probs - old_log_probs[rows])
            batch_advantages = advantages[rows]
            surrogate = torch.minimum(
                ratio * batch_advantages, torch.clamp(ratio, 1 - clip, 1 + clip) * batch_advantages
            )
            loss = -surrogate.mean() - entropy * mean_entropy
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if after_step is not None:
                after_step(rows)


__all__ = ["generalised_advantages", "normalised_advantages", "ppo_update"]
