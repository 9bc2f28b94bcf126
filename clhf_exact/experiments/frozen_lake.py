"""Section 6.1's FrozenLake (Figures 3 and 4): the paper's lake as one configuration of the pipeline.

The pipeline itself (demonstrations → learned constraint → CCPG/ICRL → exact evaluation) is
:mod:`clhf_exact.experiments.pipeline` on any :class:`~clhf_exact.experiments.pipeline.Problem`; the sweep, figures and
summaries are :mod:`clhf_exact.experiments.plan`. What is FrozenLake's is here: the named variants of
:func:`~clhf_exact.envs.frozen_lake_variant` as problems (:func:`lake_problem`, at the run's horizon) and the sweep's
point function :func:`frozen_lake_point`, whose points carry the variant's name (so the points saved by
``clhf-exact frozenlake`` keep their keys). ``clhf-exact frozenlake`` runs an
:class:`~clhf_exact.experiments.plan.ExperimentPlan` of these variants.
"""

from __future__ import annotations

from typing import Any

from clhf_exact._validation import check_choice
from clhf_exact.envs.frozen_lake import FROZEN_LAKE_VARIANTS, frozen_lake_variant
from clhf_exact.experiments.pipeline import ExperimentConfig, Problem, run_point

VARIANTS = tuple(FROZEN_LAKE_VARIANTS)
#: Demonstration sizes in trajectories; the step counts are these times H.
DEFAULT_TRAJECTORIES = (10, 20, 50, 100, 200, 500, 1000)
QUICK_TRAJECTORIES = (10, 20)
DEFAULT_OUT = "clhf-exact-frozenlake"

_PROBLEMS: dict = {}


def lake_problem(variant: str, horizon: int) -> Problem:
    """The FrozenLake variant ``variant`` (one of :data:`VARIANTS`) at horizon H as a :class:`Problem` named after
    it, cached per process."""
    check_choice("variant", variant, VARIANTS)
    key = (variant, horizon)
    if key not in _PROBLEMS:
        _PROBLEMS[key] = Problem.of(variant, frozen_lake_variant(variant, horizon=horizon))
    return _PROBLEMS[key]


def frozen_lake_point(*, variant: str, seed: int, steps: int, method: str, **config: Any) -> dict:
    """One point of the experiment on the FrozenLake variant ``variant``: :func:`~clhf_exact.experiments.pipeline.run_point`
    on :func:`lake_problem` ``(variant, H)``; the keyword ``config`` are
    :class:`~clhf_exact.experiments.pipeline.ExperimentConfig` fields (the numbers returned are described there)."""
    experiment_config = ExperimentConfig(**config)
    problem = lake_problem(variant, experiment_config.horizon)
    return run_point(problem, seed=seed, steps=steps, method=method, config=experiment_config)


__all__ = ["DEFAULT_OUT", "DEFAULT_TRAJECTORIES", "QUICK_TRAJECTORIES", "VARIANTS", "frozen_lake_point", "lake_problem"]
