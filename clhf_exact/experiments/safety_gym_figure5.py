"""Figure 5's experiment: seeds × cost sources of CCPG with PPO on SafetyPointGoal1, and its outputs.

One run is :func:`clhf_exact.experiments.safety_gym_ccpg.ccpg_point` (the method, its configuration and its
per-iteration history are there). Here: :func:`run_experiment` runs seeds × cost sources through
:func:`clhf_exact.sweeps.run_sweep` (joblib, Dask or serial; one JSON per run saved as it finishes, a rerun resumes),
each run checkpointing every iteration under ``checkpoints/`` (a rerun continues an unfinished run where it stopped),
then writes ``results.json`` with provenance (reload with :func:`load_results`), ``summary.md``
(:func:`summary_markdown`) and the figure (:func:`plot_figure5`, Figure 5 with λ's trajectory). :func:`write_outputs`
(``--report-only``) rebuilds those three from the folder at any time, from the finished runs and the checkpoints of
the unfinished ones, marking each run finished or not. :func:`add_ccpg_command` is ``clhf-exact safety-gym ccpg``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from clhf_exact._files import atomic_write_json, atomic_write_text
from clhf_exact._validation import check_positive_int
from clhf_exact.envs.safety_gym import DEFAULT_WORKERS, require_python
from clhf_exact.experiments import safety_gym as learning
from clhf_exact.experiments.reporting import cell, json_safe, mean_se, moving_average
from clhf_exact.experiments.safety_gym_ccpg import (
    COST_LABELS,
    COSTS,
    DEFAULT_DATA_DIR,
    DEFAULT_OUT,
    GOAL1,
    WINDOW_F1,
    WINDOW_SCATTER,
    CCPGConfig,
    CCPGHistory,
    ccpg_point,
    learner_config,
    pool_path,
)
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure

if TYPE_CHECKING:
    import distributed

    from clhf_exact.sweeps import SweepResult

RESULTS_FORMAT = "clhf-safety-gym-ccpg/1"
#: Per-iteration curves of each run in ``results.json`` (name there → :class:`CCPGHistory` field), the form the claim
#: report reads (:func:`clhf_exact.claims.experiments.ccpg_runs`).
CURVES = {
    "return": "return_mean",
    "return_se": "return_se",
    "violation": "violation_mean",
    "violation_se": "violation_se",
    "multiplier": "multiplier",
    "f1": "f1",
    "learned_violation": "learned_violation",
    "env_steps": "env_steps",
}


@dataclasses.dataclass(frozen=True)
class CCPGRun:
    """One (cost, seed) run as saved in ``results.json``; ``finished``: all of the configuration's iterations are
    done (a run still in progress is read from its checkpoint, :func:`gather_runs`)."""

    cost: str
    seed: int
    history: CCPGHistory
    wall_time: float
    learner: dict
    finished: bool = True

    def to_dict(self) -> dict:
        curves = {
            name: getattr(self.history, field).tolist()
            for name, field in CURVES.items()
            if name != "f1" or self.cost == "learned"
        }
        return {
            "cost": self.cost,
            "seed": self.seed,
            "finished": self.finished,
            "iterations": len(self.history),
            "wall_time": self.wall_time,
            "learner": {k: None if not math.isfinite(v) else v for k, v in self.learner.items()},
            **curves,
            "history": self.history.to_dict(),
        }

    @classmethod
    def from_dict(cls, content: dict) -> CCPGRun:
        return cls(
            content["cost"],
            int(content["seed"]),
            CCPGHistory.from_dict(content["history"]),
            float(content["wall_time"]),
            {k: math.nan if v is None else v for k, v in content["learner"].items()},
            bool(content.get("finished", True)),
        )


@dataclasses.dataclass(frozen=True)
class ExperimentResults:
    """All runs of an experiment; ``wall_time``: the runs' summed wall times (s), ``steps_per_second``: their
    environment steps per second of wall time (learner fits and updates included); ``seeds``, ``costs``: what the
    experiment asked for (runs not started yet are absent from ``runs``); ``smoke``: a ``--quick`` run."""

    config: CCPGConfig
    env_id: str
    runs: tuple
    wall_time: float
    steps_per_second: float
    seeds: tuple = ()
    costs: tuple = COSTS
    smoke: bool = False

    def budget(self) -> dict:
        """The provenance budget: the configuration's per-run numbers and, per cost, how many seeds finished."""
        c = self.config
        budget = {
            "env_id": self.env_id,
            "env_steps_per_run": c.env_steps,
            "iterations": c.iterations,
            "episodes_per_iteration": c.episodes,
            "horizon": c.horizon,
            "seeds_planned": len(self.seeds),
        }
        for cost in COSTS:
            runs = [run for run in self.runs if run.cost == cost]
            budget[f"seeds_{cost}"] = sum(run.finished for run in runs)
            budget[f"iterations_done_{cost}"] = {str(run.seed): len(run.history) for run in runs}
        budget["partial"] = any(not run.finished for run in self.runs) or len(self.runs) < len(self.seeds) * len(
            self.costs
        )
        return budget

    def to_dict(self) -> dict:
        from clhf_exact.experiments.provenance import provenance

        config = {"env_id": self.env_id, "costs": list(self.costs), "seeds": list(self.seeds), **self.config.params()}
        return {
            "format": RESULTS_FORMAT,
            "provenance": provenance("safety-gym-ccpg", config, self.budget(), smoke=self.smoke),
            "env_id": self.env_id,
            "config": self.config.params(),
            "seeds": list(self.seeds),
            "costs": list(self.costs),
            "env_steps_per_run": self.config.env_steps,
            "wall_time": self.wall_time,
            "steps_per_second": None if not math.isfinite(self.steps_per_second) else self.steps_per_second,
            "summary": summarise(self.runs),
            "runs": [run.to_dict() for run in self.runs],
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write ``results.json`` atomically (strict JSON: NaN as ``null``)."""
        return atomic_write_json(path, json_safe(self.to_dict()))


def load_results(path: str | os.PathLike[str]) -> ExperimentResults:
    """Read ``results.json`` written by :meth:`ExperimentResults.save`."""
    content = json.loads(Path(path).read_text())
    if content.get("format") != RESULTS_FORMAT:
        raise ValueError(f"path: expected a {RESULTS_FORMAT} results file, got format {content.get('format')!r}")
    speed = content.get("steps_per_second")
    smoke = bool(content.get("provenance", {}).get("smoke", False))
    return ExperimentResults(
        CCPGConfig(**content["config"]),
        content["env_id"],
        tuple(CCPGRun.from_dict(run) for run in content["runs"]),
        float(content["wall_time"]),
        math.nan if speed is None else float(speed),
        tuple(content.get("seeds", ())),
        tuple(content.get("costs", COSTS)),
        smoke,
    )


def _over_seeds(runs, field: str, window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SE over runs of the field, each run smoothed on its own iterations (trailing moving average of
    ``window``) and then padded with NaN to the longest run: at iteration k, the runs that reached k. ``(K,)`` each."""
    length = max(len(run.history) for run in runs)
    curves = np.full((len(runs), length), math.nan)
    for i, run in enumerate(runs):
        curves[i, : len(run.history)] = moving_average(getattr(run.history, field), window)
    with np.errstate(all="ignore"):
        finite = np.isfinite(curves)
        count = finite.sum(axis=0)
        mean = np.where(count > 0, np.nansum(curves, axis=0) / np.maximum(count, 1), math.nan)
        spread = np.sqrt(np.nansum((curves - mean) ** 2, axis=0) / np.maximum(count - 1, 1))
        se = np.where(count > 1, spread / np.sqrt(np.maximum(count, 1)), math.nan)
    return mean, se


def _nanmean(values) -> float:
    values = np.asarray(values, dtype=np.float64)
    return float(np.nanmean(values)) if np.isfinite(values).any() else math.nan


def summarise(runs: Sequence[CCPGRun], tail: int = 5) -> list[dict]:
    """Per cost: mean ± SE over seeds of the first iteration's, the last ``tail`` iterations' and all iterations'
    mean return, true violation, λ, F1, recall and precision, and the runs' mean wall time."""
    rows = []
    for cost in COSTS:
        group = [run for run in runs if run.cost == cost]
        if not group:
            continue
        row = {
            "cost": cost,
            "seeds": len(group),
            "finished": sum(run.finished for run in group),
            "iterations": min(len(run.history) for run in group),
        }
        for field in ("return_mean", "violation_mean", "multiplier", "f1", "recall", "precision"):
            for label, pick in (("first", lambda v: v[0]), ("last", lambda v: _nanmean(v[-tail:])), ("all", _nanmean)):
                mean, se, _ = mean_se(pick(getattr(run.history, field)) for run in group)
                row[f"{field}_{label}_mean"], row[f"{field}_{label}_se"] = mean, se
        for name in ("learner_f1",):
            row[f"{name}_mean"], row[f"{name}_se"], _ = mean_se(run.learner.get(name, math.nan) for run in group)
        row["wall_time_mean"] = float(np.mean([run.wall_time for run in group]))
        rows.append(row)
    return rows


def _cell(row: dict, key: str) -> str:
    return cell(row.get(f"{key}_mean", math.nan), row.get(f"{key}_se", math.nan))


def summary_markdown(results: ExperimentResults, tail: int = 5) -> str:
    config = results.config
    lines = [
        f"# CCPG with PPO on {results.env_id} (Section 6.2, Figure 5)",
        "",
        f"Budget per run: {config.iterations} iterations × {config.episodes} episodes × H = {config.horizon} = "
        f"{config.env_steps} environment steps; δ = {config.delta}. Wall time {results.wall_time:.0f} s summed "
        f"over {len(results.runs)} runs ({results.steps_per_second:.0f} environment steps/s overall, learner "
        f"fits and updates included)"
        + (
            ""
            if not results.budget()["partial"]
            else "; PARTIAL: runs still in progress or not started, each "
            "counted up to the iteration its checkpoint holds"
        )
        + f". Mean ± SE over seeds; 'last' = mean of the last {tail} iterations; "
        "violation = fraction of the iteration's episodes violating the TRUE constraint; F1 = I(d_w(τ) > 0) "
        "vs I(ν(τ) > 0) on the iteration's episodes.",
        "",
        "| cost | seeds (finished) | return first | return last | violation first | violation last | λ last | F1 first | "
        "F1 last | F1 all iterations | learner held-out F1 | wall time / run (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in summarise(results.runs, tail):
        lines.append(
            f"| {COST_LABELS[row['cost']]} | {row['seeds']} ({row['finished']}) | "
            f"{_cell(row, 'return_mean_first')} | "
            f"{_cell(row, 'return_mean_last')} | {_cell(row, 'violation_mean_first')} | "
            f"{_cell(row, 'violation_mean_last')} | {_cell(row, 'multiplier_last')} | "
            f"{_cell(row, 'f1_first')} | {_cell(row, 'f1_last')} | {_cell(row, 'f1_all')} | "
            f"{_cell(row, 'learner_f1')} | "
            f"{row['wall_time_mean']:.0f} |"
        )
    lines += [
        "",
        "## Per run",
        "",
        "| cost | seed | iterations done | return first → last | violation first → last | "
        "λ last | F1 first → last | wall time (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for run in results.runs:
        h = run.history

        def pair(values):
            return f"{values[0]:.3f} → {_nanmean(values[-tail:]):.3f}"

        done = f"{len(h)}" + ("" if run.finished else f" of {config.iterations} (in progress)")
        lines.append(
            f"| {run.cost} | {run.seed} | {done} | {pair(h.return_mean)} | {pair(h.violation_mean)} | "
            f"{h.multiplier[-1]:.3f} | {pair(h.f1)} | {run.wall_time:.0f} |"
        )
    lines += ["", "Configuration: " + ", ".join(f"{k} = {v}" for k, v in config.params().items()) + "."]
    return "\n".join(lines) + "\n"


def _band(ax, x, mean, se, colour, label=None):
    ax.plot(x, mean, color=colour, label=label)
    ax.fill_between(x, mean - np.nan_to_num(se), mean + np.nan_to_num(se), color=colour, alpha=0.2, linewidth=0)


def plot_figure5(
    results: ExperimentResults, path: str | os.PathLike[str], options: FigureOptions | None = None
) -> Path:
    """Figure 5 as the paper draws it, with what judging convergence needs, 2 × 3: (a) return vs true violation
    coloured by iteration, moving average 3 (the paper's left panel); (b) F1 of the learned prediction on each
    iteration's episodes vs iteration, moving average 10 (its right panel); (c) λ vs iteration; (d) return, (e)
    true violation (δ dotted), (f) the learned cost's predicted violation fraction vs iteration. Mean ± SE bands over
    seeds (a run in progress counts up to the iteration it reached); one legend under the panels. Written in
    ``options``' format; returns the path written."""
    options = check_figure_options(options)
    markers = {"learned": "o", "true": "s"}
    colours = {"learned": "C0", "true": "C3"}
    scatter = None
    with figure_style():
        fig, grid = pyplot().subplots(2, 3, figsize=options.size(0.62))
        axes = grid.ravel()
        for cost in COSTS:
            runs = [run for run in results.runs if run.cost == cost]
            if not runs:
                continue
            ret, _ = _over_seeds(runs, "return_mean", WINDOW_SCATTER)
            vio, _ = _over_seeds(runs, "violation_mean", WINDOW_SCATTER)
            iterations = np.arange(1, len(ret) + 1)
            axes[0].plot(vio, ret, color=colours[cost], alpha=0.3, linewidth=0.6)
            scatter = axes[0].scatter(
                vio,
                ret,
                c=iterations,
                cmap="viridis",
                marker=markers[cost],
                s=8,
                label=f"{COST_LABELS[cost]} (colour: iteration)",
            )
            for ax, field in ((axes[2], "multiplier"), (axes[3], "return_mean"), (axes[4], "violation_mean")):
                mean, se = _over_seeds(runs, field, 1)
                _band(ax, iterations, mean, se, colours[cost], COST_LABELS[cost])
            if cost == "learned":
                mean, se = _over_seeds(runs, "f1", WINDOW_F1)
                _band(axes[1], iterations, mean, se, colours[cost], f"F1, moving average {WINDOW_F1}")
                mean, se = _over_seeds(runs, "learned_violation", 1)
                _band(axes[5], iterations, mean, se, "C2", "predicted violation I(d_w(τ) > 0), learned cost")
                mean, se = _over_seeds(runs, "violation_mean", 1)
                axes[5].plot(iterations, mean, color=colours[cost], linestyle="--", linewidth=0.8)
        delta = results.config.delta
        axes[0].axvline(delta, color="grey", linestyle=":", label=rf"$\delta = {delta}$")
        axes[0].set_xlabel("violation probability (true cost)")
        axes[0].set_ylabel("return")
        axes[0].set_title(f"(a) return vs violation, moving average {WINDOW_SCATTER}")
        if scatter is not None:
            fig.colorbar(scatter, ax=axes[0], label="iteration")
        for ax, label in zip(axes[1:], ("F1", r"$\lambda$", "return", "P(violation)", "fraction of episodes")):
            ax.set_ylabel(label)
        axes[1].set_ylim(0, 1.02)
        axes[1].set_title("(b) F1 of the learned constraint, own episodes")
        axes[2].set_title(r"(c) multiplier $\lambda$ (mean ± SE)")
        axes[3].set_title("(d) return (mean ± SE)")
        axes[4].axhline(delta, color="grey", linestyle=":")
        axes[4].set_title("(e) violation probability, true cost")
        axes[5].axhline(delta, color="grey", linestyle=":")
        axes[5].set_title("(f) predicted vs true (dashed)")
        for ax in axes[1:]:
            ax.set_xlabel("iteration")
        figure_legend(fig, axes, ncols=3)
        counts = {cost: [run for run in results.runs if run.cost == cost] for cost in COSTS}
        seeds = ", ".join(
            f"{cost}: {sum(run.finished for run in runs)} of {len(runs)} seeds finished"
            for cost, runs in counts.items()
            if runs
        )
        c = results.config
        fig.suptitle(
            f"{results.env_id}: CCPG + PPO, {c.iterations} iterations × {c.episodes} episodes × $H = "
            f"{c.horizon}$, $\\delta = {c.delta}$\n({seeds})"  # two lines: one is wider than the figure
        )
        return save_figure(fig, path, options)


@dataclasses.dataclass(frozen=True)
class CCPGReport:
    """What :func:`run_experiment` produced: the results, the sweep, and the files written."""

    results: ExperimentResults
    sweep: SweepResult | None
    json: Path
    markdown: Path
    figure: Path
    summary: str


def _check_seeds(seeds) -> tuple[int, ...]:
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        seeds = range(check_positive_int("seeds", seeds, minimum=1))
    try:
        seeds = tuple(check_positive_int("seeds", s, minimum=0) for s in seeds)
    except TypeError:
        raise ValueError(f"seeds: expected a number of seeds or a list of seeds, got {seeds!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: expected distinct seeds, at least one, got {list(seeds)}")
    return seeds


def run_experiment(
    config: CCPGConfig | None = None,
    out_dir: str | os.PathLike[str] = DEFAULT_OUT,
    *,
    costs: Sequence[str] = COSTS,
    seeds: int | Iterable[int] = 3,
    env_id: str = GOAL1,
    data_dir: str | os.PathLike[str] = DEFAULT_DATA_DIR,
    python: str | os.PathLike[str] | None = None,
    backend: str = "joblib",
    n_jobs: int | None = None,
    client: distributed.Client | None = None,
    progress: bool = True,
    workers: int | None = None,
    checkpoints: bool = True,
    figure: FigureOptions | None = None,
    smoke: bool = False,
) -> CCPGReport:
    """Seeds × cost sources through :func:`~clhf_exact.sweeps.run_sweep` (saved per run under ``out_dir/sweep``,
    resumable), then ``results.json``, ``summary.md`` and ``figure.png`` in ``out_dir``.

    The demonstration pool (learned cost) is collected or extended once here, before the sweep, so that parallel
    points only read the cache. ``n_jobs`` defaults to 1: each point drives its own simulator server(s), ``workers``
    server processes each (:class:`~clhf_exact.envs.safety_gym.SafetyGymEnv`). Runs go seed by seed (both costs of
    seed 0 first). ``checkpoints``: every run checkpoints each iteration under ``out_dir/checkpoints`` and a rerun
    continues an unfinished run where it stopped (:func:`~clhf_exact.experiments.safety_gym_ccpg.train_ccpg`).
    """
    from clhf_exact.sweeps import grid, run_sweep

    config = config or CCPGConfig()
    if not isinstance(config, CCPGConfig):
        raise ValueError(f"config: expected a CCPGConfig, got {type(config).__name__}")
    costs = tuple(costs)
    if not costs or any(cost not in COSTS for cost in costs) or len(set(costs)) != len(costs):
        raise ValueError(f"costs: expected distinct values among {COSTS}, got {list(costs)}")
    seeds = _check_seeds(seeds)
    python = str(require_python(python))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if "learned" in costs:
        learning.collect_demonstrations(
            env_id, learner_config(config), python=python, cache=pool_path(data_dir, env_id, config), progress=progress
        )
    figure = check_figure_options(figure)
    fixed = {
        "env_id": env_id,
        "data_dir": str(data_dir),
        "python": python,
        "workers": workers,
        "checkpoint_dir": str((out_dir / "checkpoints").absolute()) if checkpoints else None,
        **config.params(),
    }
    points = [dict(point, **fixed) for point in grid(seed=list(seeds), cost=list(costs))]
    sweep = run_sweep(
        ccpg_point,
        points,
        out_dir=out_dir / "sweep",
        backend=backend,
        n_jobs=1 if n_jobs is None and backend == "joblib" else n_jobs,
        client=client,
        progress=progress,
    )
    return write_outputs(
        config, out_dir, costs=costs, seeds=seeds, env_id=env_id, smoke=smoke, figure=figure, sweep=sweep
    )


def _matches(params: dict, cost: str, seed: int, env_id: str, config: CCPGConfig) -> bool:
    return (params.get("cost"), params.get("seed"), params.get("env_id")) == (cost, seed, env_id) and all(
        params.get(key) == value for key, value in config.params().items()
    )


def gather_runs(
    config: CCPGConfig,
    out_dir: str | os.PathLike[str],
    *,
    costs: Sequence[str] = COSTS,
    seeds: int | Iterable[int] = 3,
    env_id: str = GOAL1,
) -> list[CCPGRun]:
    """The runs of an experiment folder, finished or not: per seed and cost, the saved sweep result if the run
    finished (``out_dir/sweep``), else what its checkpoint holds (``out_dir/checkpoints``, :func:`~clhf_exact.
    experiments.safety_gym_ccpg.read_checkpoint`: the iterations done so far, ``finished=False``), else nothing
    (not started). Wall time: the iterations' own times plus the learner's fit."""
    from clhf_exact.experiments.safety_gym_ccpg import checkpoint_history, checkpoint_path, read_checkpoint
    from clhf_exact.sweeps import load_sweep

    out_dir = Path(out_dir)
    seeds = _check_seeds(seeds)
    saved = []
    if (out_dir / "sweep").is_dir():
        sweep = load_sweep(out_dir / "sweep")
        saved = [(dict(point), result) for point, result in zip(sweep.points, sweep.results) if result is not None]
    runs = []
    for seed in seeds:
        for cost in costs:
            found = [result for params, result in saved if _matches(params, cost, seed, env_id, config)]
            if found:
                result = found[0]
                history = CCPGHistory.from_flat(result)
                learner = {
                    key: math.nan if result[key] is None else result[key]
                    for key in result
                    if key.startswith("learner_")
                }
                finished = True
            else:
                path = checkpoint_path(out_dir / "checkpoints", env_id, cost, seed)
                if not path.exists():
                    continue
                content = read_checkpoint(path)
                identity = content["identity"]
                expected = {key: value for key, value in config.params().items() if key != "iterations"}
                if identity["config"] != expected or identity["env_id"] != env_id:
                    continue  # a checkpoint of another configuration in the same folder
                history = checkpoint_history(content)
                learner = {key: value for key, value in content["extra"].items() if key.startswith("learner_")}
                finished = len(history) >= config.iterations
            fit = learner.get("learner_seconds", math.nan)
            wall = float(np.nansum(history.wall_time)) + (fit if math.isfinite(fit) else 0.0)
            runs.append(CCPGRun(cost, seed, history, wall, learner, finished))
    return runs


def write_outputs(
    config: CCPGConfig,
    out_dir: str | os.PathLike[str],
    *,
    costs: Sequence[str] = COSTS,
    seeds: int | Iterable[int] = 3,
    env_id: str = GOAL1,
    smoke: bool = False,
    figure: FigureOptions | None = None,
    sweep: SweepResult | None = None,
) -> CCPGReport:
    """(Re)build ``results.json`` (with provenance), ``summary.md`` and the figure of ``out_dir`` from its finished
    runs and the checkpoints of the unfinished ones (:func:`gather_runs`): the evidence can be written while runs
    are still going (``clhf-exact safety-gym ccpg ... --report-only``)."""
    figure = check_figure_options(figure)
    costs, seeds = tuple(costs), _check_seeds(seeds)
    out_dir = Path(out_dir)
    runs = gather_runs(config, out_dir, costs=costs, seeds=seeds, env_id=env_id)
    run_time = sum(run.wall_time for run in runs)
    speed = (
        sum(float(run.history.env_steps[-1]) for run in runs if len(run.history)) / run_time
        if run_time > 0
        else math.nan
    )
    results = ExperimentResults(config, env_id, tuple(runs), run_time, speed, seeds, costs, smoke)
    json_path = results.save(out_dir / "results.json")
    text = summary_markdown(results) if runs else "no run started\n"
    markdown = atomic_write_text(out_dir / "summary.md", text)
    figure_path = plot_figure5(results, out_dir / "figure.png", figure) if runs else figure.path(out_dir / "figure")
    return CCPGReport(results, sweep, json_path, markdown, figure_path, text)


# ----------------------------------------------------------------------------------------------------------------
# Command line


def _run_ccpg(args) -> int:
    from clhf_exact._arguments import figure_options

    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.quick and args.paper:
        args.parser.error("--quick and --paper: expected at most one preset")
    overrides = {
        key: value
        for key, value in (
            ("iterations", args.iterations),
            ("episodes", args.episodes_per_iteration),
            ("horizon", args.horizon),
            ("dual_learning_rate", args.dual_learning_rate),
        )
        if value is not None
    }
    try:
        preset = CCPGConfig.quick if args.quick else CCPGConfig.paper if args.paper else CCPGConfig
        config = preset(**overrides)
        seeds = _check_seeds(args.seeds if args.seeds is not None else (1 if args.quick else 5 if args.paper else 3))
        costs = COSTS if args.cost == "both" else (args.cost,)
        if args.report_only:
            report = write_outputs(
                config, args.out, costs=costs, seeds=seeds, smoke=args.quick, figure=figure_options(args)
            )
        else:
            python = require_python(args.python)
    except (ValueError, RuntimeError) as error:
        args.parser.error(str(error))
    if args.report_only:
        print(report.summary)
        print(f"numbers: {report.json}\nsummary: {report.markdown}\nfigure: {report.figure}")
        return 0
    print(
        f"CCPG + PPO on {GOAL1}: costs {', '.join(costs)}; seeds {list(seeds)}; {config.iterations} iterations × "
        f"{config.episodes} episodes × H = {config.horizon} = {config.env_steps} steps per run; simulator "
        f"{python} -> {args.out}"
    )
    report = run_experiment(
        config,
        args.out,
        costs=costs,
        seeds=seeds,
        data_dir=args.data_dir,
        python=python,
        backend=args.backend,
        n_jobs=args.n_jobs,
        progress=not args.no_progress,
        workers=args.workers,
        checkpoints=not args.no_checkpoints,
        figure=figure_options(args),
        smoke=args.quick,
    )
    print(report.summary)
    print(f"numbers: {report.json}\nsummary: {report.markdown}\nfigure: {report.figure}")
    assert report.sweep is not None  # run_experiment always sweeps; only write_outputs alone has no sweep
    if report.sweep.failures:
        print(f"{len(report.sweep.failures)} runs failed; first: {report.sweep.failures[0].message}", file=sys.stderr)
        return 1
    return 0


def add_ccpg_command(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> argparse.ArgumentParser:
    """Add ``ccpg`` to the ``safety-gym`` subcommands."""
    run = commands.add_parser(
        "ccpg",
        help="CCPG integrated into PPO on SafetyPointGoal1 with the learned and/or true cost (Figure 5)",
        description="CCPG (Algorithm 1) with PPO on SafetyPointGoal1-v0, δ = 0.1, optimising the learned cost (the "
        "decision function fitted on the goal-seeking demonstrations) and/or the true cost; per "
        "iteration return, violation under the true cost and F1 of the learned prediction. Seeds × "
        "costs run through the joblib/Dask sweep machinery, saved per run (a rerun resumes). Default "
        f"budget: {CCPGConfig().iterations} iterations × {CCPGConfig().episodes} episodes × H = 200, 3 "
        f"seeds; --paper: {CCPGConfig.paper().iterations} × {CCPGConfig.paper().episodes} × 200, 5 seeds "
        "(the paper states no budget for Figure 5; this is a reading of it).",
    )
    run.add_argument("--cost", default="both", choices=["learned", "true", "both"], help="cost source (default both)")
    run.add_argument("--seeds", type=int, default=None, help="number of seeds 0..N-1 (default 3; 1 --quick, 5 --paper)")
    run.add_argument("--iterations", type=int, default=None, help="CCPG iterations per run (default 40)")
    run.add_argument("--episodes-per-iteration", type=int, default=None, help="N_B (default 8)")
    run.add_argument("--horizon", type=int, default=None, help="H (default 200)")
    run.add_argument(
        "--dual-learning-rate",
        type=float,
        default=None,
        help=f"α_λ of line 17 (default {CCPGConfig().dual_learning_rate:g})",
    )
    run.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    run.add_argument(
        "--data-dir",
        default=DEFAULT_DATA_DIR,
        help=f"where the demonstration pool is cached (default {DEFAULT_DATA_DIR}, shared with `run`)",
    )
    run.add_argument("--python", default=None, help="the simulator's interpreter (default: discovered)")
    run.add_argument("--backend", default="joblib", choices=["joblib", "dask", "serial"], help="sweep backend")
    run.add_argument("--n-jobs", type=int, default=None, help="parallel runs (default 1: the cores are shared)")
    run.add_argument("--quick", action="store_true", help="smoke test: 3 iterations × 4 episodes × H = 20, 1 seed")
    run.add_argument(
        "--paper",
        action="store_true",
        help="the full-scale reading of Figure 5: 500 iterations × 16 episodes × H = 200, 5 seeds",
    )
    run.add_argument(
        "--workers",
        type=int,
        default=None,
        help=f"simulator server processes per run (default min({DEFAULT_WORKERS}, episodes))",
    )
    run.add_argument(
        "--no-checkpoints",
        action="store_true",
        help="do not checkpoint each iteration under OUT/checkpoints (default: checkpoint and resume)",
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: (re)build OUT/results.json, summary.md and the figure from the finished runs "
        "and the checkpoints of the unfinished ones (the same preset and --seeds/--cost as the run)",
    )
    from clhf_exact._arguments import add_figure_options

    add_figure_options(run)
    run.set_defaults(handler=_run_ccpg, parser=run)
    return run


__all__ = [
    "CCPGReport",
    "CCPGRun",
    "ExperimentResults",
    "add_ccpg_command",
    "gather_runs",
    "load_results",
    "plot_figure5",
    "run_experiment",
    "summarise",
    "summary_markdown",
    "write_outputs",
]
