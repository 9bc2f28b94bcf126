"""Figure 5's experiment: seeds × cost sources of CCPG with PPO on SafetyPointGoal1, and its outputs.

One run is :func:`clhf_exact.experiments.safety_gym_ccpg.ccpg_point` (the method, its configuration and its
per-iteration history are there). Here: :func:`run_experiment` runs seeds × cost sources through
:func:`clhf_exact.sweeps.run_sweep` (joblib, Dask or serial; one JSON per run saved as it finishes, a rerun resumes),
then writes ``results.json`` (reload with :func:`load_results`), ``summary.md`` (:func:`summary_markdown`) and
``figure.png`` (:func:`plot_figure5`, Figure 5's analogue); :func:`add_ccpg_command` is ``clhf-exact safety-gym ccpg``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from clhf_exact._validation import check_positive_int
from clhf_exact.envs.safety_gym import require_python
from clhf_exact.experiments import safety_gym as learning
from clhf_exact.experiments.reporting import (
    FigureOptions,
    cell,
    check_figure_options,
    figure_legend,
    figure_style,
    json_safe,
    mean_se,
    moving_average,
    pyplot,
    save_figure,
)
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


@dataclasses.dataclass(frozen=True)
class CCPGRun:
    """One (cost, seed) run as saved in ``results.json``."""

    cost: str
    seed: int
    history: CCPGHistory
    wall_time: float
    learner: dict

    def to_dict(self) -> dict:
        return {"cost": self.cost, "seed": self.seed, "wall_time": self.wall_time,
                "learner": {k: None if not math.isfinite(v) else v for k, v in self.learner.items()},
                "history": self.history.to_dict()}

    @classmethod
    def from_dict(cls, content: dict) -> CCPGRun:
        return cls(content["cost"], int(content["seed"]), CCPGHistory.from_dict(content["history"]),
                   float(content["wall_time"]),
                   {k: math.nan if v is None else v for k, v in content["learner"].items()})


@dataclasses.dataclass(frozen=True)
class ExperimentResults:
    """All runs of an experiment; ``wall_time``: the runs' summed wall times (s), ``steps_per_second``: their
    environment steps per second of wall time (learner fits and updates included)."""

    config: CCPGConfig
    env_id: str
    runs: tuple
    wall_time: float
    steps_per_second: float

    def to_dict(self) -> dict:
        return {"format": "clhf-safety-gym-ccpg/1", "env_id": self.env_id, "config": self.config.params(),
                "env_steps_per_run": self.config.env_steps, "wall_time": self.wall_time,
                "steps_per_second": None if not math.isfinite(self.steps_per_second) else self.steps_per_second,
                "summary": summarise(self.runs), "runs": [run.to_dict() for run in self.runs]}

    def save(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(json_safe(self.to_dict()), indent=1) + "\n")
        return path


def load_results(path) -> ExperimentResults:
    """Read ``results.json`` written by :meth:`ExperimentResults.save`."""
    content = json.loads(Path(path).read_text())
    if content.get("format") != "clhf-safety-gym-ccpg/1":
        raise ValueError(f"path: expected a clhf-safety-gym-ccpg/1 results file, got format {content.get('format')!r}")
    speed = content.get("steps_per_second")
    return ExperimentResults(CCPGConfig(**content["config"]), content["env_id"],
                             tuple(CCPGRun.from_dict(run) for run in content["runs"]), float(content["wall_time"]),
                             math.nan if speed is None else float(speed))


def _over_seeds(runs, field: str, window: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Mean and SE over runs of the (smoothed) field, truncated to the shortest run, ``(K,)`` each."""
    length = min(len(run.history) for run in runs)
    curves = np.array([moving_average(getattr(run.history, field)[:length], window) for run in runs])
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


def summarise(runs, tail: int = 5) -> list[dict]:
    """Per cost: mean ± SE over seeds of the first iteration's, the last ``tail`` iterations' and all iterations'
    mean return, true violation, λ, F1, recall and precision, and the runs' mean wall time."""
    rows = []
    for cost in COSTS:
        group = [run for run in runs if run.cost == cost]
        if not group:
            continue
        row = {"cost": cost, "seeds": len(group), "iterations": min(len(run.history) for run in group)}
        for field in ("return_mean", "violation_mean", "multiplier", "f1", "recall", "precision"):
            for label, pick in (("first", lambda v: v[0]), ("last", lambda v: _nanmean(v[-tail:])),
                                ("all", _nanmean)):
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
    lines = [f"# CCPG with PPO on {results.env_id} (Section 6.2, Figure 5)", "",
             f"Budget per run: {config.iterations} iterations × {config.episodes} episodes × H = {config.horizon} = "
             f"{config.env_steps} environment steps; δ = {config.delta}. Wall time {results.wall_time:.0f} s summed "
             f"over {len(results.runs)} runs run one at a time ({results.steps_per_second:.0f} environment steps/s overall, learner "
             f"fits and updates included). Mean ± SE over seeds; 'last' = mean of the last {tail} iterations; "
             "violation = fraction of the iteration's episodes violating the TRUE constraint; F1 = I(d_w(τ) > 0) "
             "vs I(ν(τ) > 0) on the iteration's episodes.", "",
             "| cost | seeds | return first | return last | violation first | violation last | λ last | F1 first | "
             "F1 last | F1 all iterations | learner held-out F1 | wall time / run (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for row in summarise(results.runs, tail):
        lines.append(f"| {COST_LABELS[row['cost']]} | {row['seeds']} | {_cell(row, 'return_mean_first')} | "
                     f"{_cell(row, 'return_mean_last')} | {_cell(row, 'violation_mean_first')} | "
                     f"{_cell(row, 'violation_mean_last')} | {_cell(row, 'multiplier_last')} | "
                     f"{_cell(row, 'f1_first')} | {_cell(row, 'f1_last')} | {_cell(row, 'f1_all')} | "
                     f"{_cell(row, 'learner_f1')} | "
                     f"{row['wall_time_mean']:.0f} |")
    lines += ["", "## Per run", "", "| cost | seed | return first → last | violation first → last | F1 first → last | "
              "wall time (s) |", "| --- | --- | --- | --- | --- | --- |"]
    for run in results.runs:
        h = run.history

        def pair(values):
            return f"{values[0]:.3f} → {_nanmean(values[-tail:]):.3f}"
        lines.append(f"| {run.cost} | {run.seed} | {pair(h.return_mean)} | {pair(h.violation_mean)} | "
                     f"{pair(h.f1)} | {run.wall_time:.0f} |")
    lines += ["", "Configuration: " + ", ".join(f"{k} = {v}" for k, v in config.params().items()) + "."]
    return "\n".join(lines) + "\n"


def plot_figure5(results: ExperimentResults, path, options: FigureOptions | None = None) -> Path:
    """Figure 5's analogue, 2 × 2: return vs true violation coloured by iteration (moving average 3), F1 vs iteration
    (moving average 10, SE band over seeds), and return and violation vs iteration (SE bands); one legend under the
    panels. Written in ``options``' format; returns the path written."""
    options = check_figure_options(options)
    markers = {"learned": "o", "true": "s"}
    colours = {"learned": "C0", "true": "C3"}
    scatter = None
    with figure_style():
        fig, grid = pyplot().subplots(2, 2, figsize=options.size(0.72))
        axes = grid.ravel()
        for cost in COSTS:
            runs = [run for run in results.runs if run.cost == cost]
            if not runs:
                continue
            ret, _ = _over_seeds(runs, "return_mean", WINDOW_SCATTER)
            vio, _ = _over_seeds(runs, "violation_mean", WINDOW_SCATTER)
            iterations = np.arange(1, len(ret) + 1)
            axes[0].plot(vio, ret, color=colours[cost], alpha=0.3, linewidth=0.6)
            scatter = axes[0].scatter(vio, ret, c=iterations, cmap="viridis", marker=markers[cost], s=10,
                                      label=f"{COST_LABELS[cost]} (colour: iteration)")
            for ax, field in ((axes[2], "return_mean"), (axes[3], "violation_mean")):
                mean, se = _over_seeds(runs, field, 1)
                ax.plot(iterations, mean, color=colours[cost], label=COST_LABELS[cost])
                ax.fill_between(iterations, mean - np.nan_to_num(se), mean + np.nan_to_num(se), color=colours[cost],
                                alpha=0.2, linewidth=0)
            if cost == "learned":
                mean, se = _over_seeds(runs, "f1", WINDOW_F1)
                axes[1].plot(iterations, mean, color=colours[cost], label=f"F1, moving average {WINDOW_F1}")
                axes[1].fill_between(iterations, mean - np.nan_to_num(se), mean + np.nan_to_num(se),
                                     color=colours[cost], alpha=0.2, linewidth=0)
        axes[0].axvline(results.config.delta, color="grey", linestyle=":", label=rf"$\delta = {results.config.delta}$")
        axes[0].set_xlabel("violation probability (true cost)")
        axes[0].set_ylabel("return")
        axes[0].set_title(f"return vs violation (moving average {WINDOW_SCATTER})")
        if scatter is not None:
            fig.colorbar(scatter, ax=axes[0], label="iteration")
        axes[1].set_ylim(0, 1.02)
        axes[1].set_xlabel("iteration")
        axes[1].set_title("F1 of the learned constraint on each iteration's episodes")
        axes[2].set_xlabel("iteration")
        axes[2].set_title("return (mean ± SE over seeds)")
        axes[3].axhline(results.config.delta, color="grey", linestyle=":")
        axes[3].set_xlabel("iteration")
        axes[3].set_title("violation probability, true cost (mean ± SE)")
        figure_legend(fig, axes, ncols=3)
        seeds = max(len([run for run in results.runs if run.cost == cost]) for cost in COSTS)
        c = results.config
        fig.suptitle(f"{results.env_id}: CCPG + PPO, {c.iterations} iterations × {c.episodes} episodes × $H = "
                     f"{c.horizon}$, $\\delta = {c.delta}$, {seeds} seeds")
        return save_figure(fig, path, options)


@dataclasses.dataclass(frozen=True)
class CCPGReport:
    """What :func:`run_experiment` produced: the results, the sweep, and the files written."""

    results: ExperimentResults
    sweep: object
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


def run_experiment(config: CCPGConfig | None = None, out_dir=DEFAULT_OUT, *, costs: Sequence[str] = COSTS,
                   seeds=3, env_id: str = GOAL1, data_dir=DEFAULT_DATA_DIR, python=None, backend: str = "joblib",
                   n_jobs: int | None = None, client=None, progress: bool = True) -> CCPGReport:
    """Seeds × cost sources through :func:`~clhf_exact.sweeps.run_sweep` (saved per run under ``out_dir/sweep``,
    resumable), then ``results.json``, ``summary.md`` and ``figure.png`` in ``out_dir``.

    The demonstration pool (learned cost) is collected or extended once here, before the sweep, so that parallel
    points only read the cache. ``n_jobs`` defaults to 1: each point drives its own simulator server.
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
        learning.collect_demonstrations(env_id, learner_config(config), python=python,
                               cache=pool_path(data_dir, env_id, config), progress=progress)
    fixed = {"env_id": env_id, "data_dir": str(data_dir), "python": python, **config.params()}
    points = [dict(point, **fixed) for point in grid(cost=list(costs), seed=list(seeds))]
    sweep = run_sweep(ccpg_point, points, out_dir=out_dir / "sweep", backend=backend,
                      n_jobs=1 if n_jobs is None and backend == "joblib" else n_jobs, client=client,
                      progress=progress)
    runs = []
    for point, result in zip(sweep.points, sweep.results):
        if result is None:
            continue
        learner = {key: math.nan if result[key] is None else result[key] for key in result
                   if key.startswith("learner_")}
        runs.append(CCPGRun(point["cost"], point["seed"], CCPGHistory.from_flat(result), result["wall_time"],
                            learner))
    # The runs' own wall times, so that a rerun reusing saved runs still reports what they took.
    run_time = sum(run.wall_time for run in runs)
    speed = sum(float(run.history.env_steps[-1]) for run in runs) / run_time if run_time > 0 else math.nan
    results = ExperimentResults(config, env_id, tuple(runs), run_time, speed)
    json_path = results.save(out_dir / "results.json")
    text = summary_markdown(results) if runs else "no run finished\n"
    markdown = out_dir / "summary.md"
    markdown.write_text(text)
    figure = plot_figure5(results, out_dir / "figure.png") if runs else out_dir / "figure.png"
    return CCPGReport(results, sweep, json_path, markdown, figure, text)


# ----------------------------------------------------------------------------------------------------------------
# Command line


def _run_ccpg(args) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    if args.quick and args.paper:
        args.parser.error("--quick and --paper: expected at most one preset")
    overrides = {key: value for key, value in (("iterations", args.iterations),
                                               ("episodes", args.episodes_per_iteration),
                                               ("horizon", args.horizon),
                                               ("dual_learning_rate", args.dual_learning_rate)) if value is not None}
    try:
        preset = CCPGConfig.quick if args.quick else CCPGConfig.paper if args.paper else CCPGConfig
        config = preset(**overrides)
        seeds = args.seeds if args.seeds is not None else (1 if args.quick else 5 if args.paper else 3)
        seeds = _check_seeds(seeds)
        costs = COSTS if args.cost == "both" else (args.cost,)
        python = require_python(args.python)
    except (ValueError, RuntimeError) as error:
        args.parser.error(str(error))
    print(f"CCPG + PPO on {GOAL1}: costs {', '.join(costs)}; seeds {list(seeds)}; {config.iterations} iterations × "
          f"{config.episodes} episodes × H = {config.horizon} = {config.env_steps} steps per run; simulator "
          f"{python} -> {args.out}")
    report = run_experiment(config, args.out, costs=costs, seeds=seeds, data_dir=args.data_dir, python=python,
                            backend=args.backend, n_jobs=args.n_jobs, progress=not args.no_progress)
    print(report.summary)
    print(f"numbers: {report.json}\nsummary: {report.markdown}\nfigure: {report.figure}")
    if report.sweep.failures:
        print(f"{len(report.sweep.failures)} runs failed; first: {report.sweep.failures[0].message}", file=sys.stderr)
        return 1
    return 0


def add_ccpg_command(commands) -> argparse.ArgumentParser:
    """Add ``ccpg`` to the ``safety-gym`` subcommands."""
    run = commands.add_parser(
        "ccpg", help="CCPG integrated into PPO on SafetyPointGoal1 with the learned and/or true cost (Figure 5)",
        description="CCPG (Algorithm 1) with PPO on SafetyPointGoal1-v0, δ = 0.1, optimising the learned cost (the "
                    "decision function fitted on the goal-seeking demonstrations) and/or the true cost; per "
                    "iteration return, violation under the true cost and F1 of the learned prediction. Seeds × "
                    "costs run through the joblib/Dask sweep machinery, saved per run (a rerun resumes). Default "
                    f"budget: {CCPGConfig().iterations} iterations × {CCPGConfig().episodes} episodes × H = 200, 3 "
                    f"seeds; --paper: {CCPGConfig.paper().iterations} × {CCPGConfig.paper().episodes} × 200, 5 seeds "
                    "(the paper states no budget for Figure 5; this is a reading of it).")
    run.add_argument("--cost", default="both", choices=["learned", "true", "both"], help="cost source (default both)")
    run.add_argument("--seeds", type=int, default=None, help="number of seeds 0..N-1 (default 3; 1 --quick, 5 --paper)")
    run.add_argument("--iterations", type=int, default=None, help="CCPG iterations per run (default 40)")
    run.add_argument("--episodes-per-iteration", type=int, default=None, help="N_B (default 8)")
    run.add_argument("--horizon", type=int, default=None, help="H (default 200)")
    run.add_argument("--dual-learning-rate", type=float, default=None,
                     help=f"α_λ of line 17 (default {CCPGConfig().dual_learning_rate:g})")
    run.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    run.add_argument("--data-dir", default=DEFAULT_DATA_DIR,
                     help=f"where the demonstration pool is cached (default {DEFAULT_DATA_DIR}, shared with `run`)")
    run.add_argument("--python", default=None, help="the simulator's interpreter (default: discovered)")
    run.add_argument("--backend", default="joblib", choices=["joblib", "dask", "serial"], help="sweep backend")
    run.add_argument("--n-jobs", type=int, default=None, help="parallel runs (default 1: the cores are shared)")
    run.add_argument("--quick", action="store_true", help="smoke test: 3 iterations × 4 episodes × H = 20, 1 seed")
    run.add_argument("--paper", action="store_true",
                     help="the full-scale reading of Figure 5: 500 iterations × 16 episodes × H = 200, 5 seeds")
    run.add_argument("--no-progress", action="store_true", help="no progress bars")
    run.set_defaults(handler=_run_ccpg, parser=run)
    return run


__all__ = [
    "CCPGReport",
    "CCPGRun",
    "ExperimentResults",
    "add_ccpg_command",
    "load_results",
    "plot_figure5",
    "run_experiment",
    "summarise",
    "summary_markdown",
]
