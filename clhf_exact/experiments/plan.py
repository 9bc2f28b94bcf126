"""Section 6.1's experiment on many problems: the sweep, Figures 3 and 4, and the summary (the scaffold's driver).

An :class:`ExperimentPlan` is problems × seeds × demonstration sizes × methods under one
:class:`~clhf_exact.experiments.pipeline.ExperimentConfig`. The problems are the paper's FrozenLake variants by name
(``variants``, :mod:`clhf_exact.experiments.frozen_lake`) and/or any
:class:`~clhf_exact.experiments.pipeline.Problem` (``problems``: an MDP with true costs and δ, e.g. Gymnasium's
``FrozenLake-v1`` 8×8 read by :func:`clhf_exact.envs.gymnasium_mdp` with costs of one's own). :func:`run_experiment`
runs every point of the plan with :func:`~clhf_exact.sweeps.run_sweep` (joblib, Dask or serial; saved per point,
resumable), then writes the Figure 3 and 4 analogues per problem and a summary (mean ± standard error over seeds) as
Markdown and JSON. ``clhf-exact frozenlake`` is its command line for the FrozenLake variants.

Saved points: a FrozenLake point carries ``variant`` (its name), a :class:`Problem`'s point carries ``problem`` (its
name) and ``fingerprint`` (:attr:`Problem.fingerprint`: a changed MDP, cost or δ under the same name is recomputed,
not confused with the old one).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from clhf_exact._files import atomic_write_text
from clhf_exact._validation import MAX_STEPS, check_choice, check_positive_int
from clhf_exact.experiments.frozen_lake import (
    DEFAULT_OUT,
    DEFAULT_TRAJECTORIES,
    QUICK_TRAJECTORIES,
    VARIANTS,
    frozen_lake_point,
    lake_problem,
)
from clhf_exact.experiments.pipeline import (
    ICRL,
    LEARNED_METHODS,
    METHOD_LABELS,
    METHODS,
    OPTIMIZER_LABELS,
    PREDICTED_COSTS,
    TRUE_COSTS,
    ExperimentConfig,
    Problem,
    point_curve,
    reference,
    run_point,
)
from clhf_exact.experiments.provenance import provenance
from clhf_exact.experiments.reporting import cell, json_safe, mean_se, moving_average
from clhf_exact.figures import FigureOptions, check_figure_options, figure_legend, figure_style, pyplot, save_figure
from clhf_exact.sweeps import BACKENDS, Point, SweepResult, load_sweep, run_sweep

if TYPE_CHECKING:
    import distributed

#: Figure 4's moving-average window.
MOVING_AVERAGE_WINDOW = 5


def _distinct(name: str, values, allowed: Sequence[str] | None = None, *, empty: bool = False) -> tuple:
    if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
        raise ValueError(f"{name}: expected a list, got {type(values).__name__} {values!r}")
    values = tuple(values)
    if not values and not empty:
        raise ValueError(f"{name}: expected at least one value, got an empty list")
    if len(set(values)) != len(values):
        raise ValueError(f"{name}: expected distinct values, got {list(values)}")
    if allowed is not None:
        for value in values:
            check_choice(name, value, allowed)
    return values


@dataclasses.dataclass(frozen=True)
class ExperimentPlan:
    """What :func:`run_experiment` runs: problems × seeds × demonstration sizes × methods under one config.

    Attributes:
        variants: names of :data:`~clhf_exact.envs.FROZEN_LAKE_VARIANTS` (``"paper"``, ``"binding"``), the FrozenLake
            problems; default both, or none when ``problems`` are given.
        problems: further :class:`~clhf_exact.experiments.pipeline.Problem` s (distinct names, none a variant's
            name), each of horizon ``config.horizon``.
        seeds: the number of seeds (0 .. seeds − 1; the paper uses 5).
        steps: demonstration sizes in steps, each a positive multiple of H (default
            :data:`~clhf_exact.experiments.frozen_lake.DEFAULT_TRAJECTORIES` · H).
        methods: a subset of :data:`~clhf_exact.experiments.pipeline.METHODS`.
        config: the :class:`ExperimentConfig`.
    """

    # None (the default) is replaced by a tuple in __post_init__, so the fields are read as tuples.
    variants: tuple = None  # type: ignore[assignment]
    seeds: int = 5
    steps: tuple = None  # type: ignore[assignment]
    methods: tuple = METHODS
    config: ExperimentConfig = ExperimentConfig()
    problems: tuple = ()

    def __post_init__(self) -> None:
        if not isinstance(self.config, ExperimentConfig):
            raise ValueError(f"config: expected an ExperimentConfig, got {type(self.config).__name__}")
        horizon = self.config.horizon
        problems = _distinct("problems", self.problems, empty=True)
        for problem in problems:
            if not isinstance(problem, Problem):
                raise TypeError(f"problems: expected Problem objects, got {type(problem).__name__}")
            if problem.mdp.horizon != horizon:
                raise ValueError(
                    f"problems: expected MDPs of horizon config.horizon = {horizon}, got "
                    f"{problem.name!r} with H = {problem.mdp.horizon}"
                )
        names = [problem.name for problem in problems]
        if len(set(names)) != len(names) or set(names) & set(VARIANTS):
            raise ValueError(
                f"problems: expected distinct names, none of them a FrozenLake variant {list(VARIANTS)}, got {names}"
            )
        object.__setattr__(self, "problems", problems)
        variants = (() if problems else VARIANTS) if self.variants is None else self.variants
        object.__setattr__(self, "variants", _distinct("variants", variants, VARIANTS, empty=bool(problems)))
        check_positive_int("seeds", self.seeds)
        steps = tuple(k * horizon for k in DEFAULT_TRAJECTORIES) if self.steps is None else self.steps
        steps = _distinct("steps", steps)
        for value in steps:
            if (
                isinstance(value, (bool, np.bool_))
                or not isinstance(value, (int, np.integer))
                or value < horizon
                or value % horizon
            ):
                raise ValueError(
                    f"steps: expected positive multiples of the horizon H = {horizon} (K·H steps of K "
                    f"trajectories), got {value!r}"
                )
            if value > MAX_STEPS:
                raise ValueError(
                    f"steps: expected at most {MAX_STEPS:,} demonstration steps per size (the sampled "
                    f"trajectories are held in memory), got {value:,}"
                )
        object.__setattr__(self, "steps", tuple(sorted(int(value) for value in steps)))
        object.__setattr__(self, "methods", _distinct("methods", self.methods, METHODS))

    @classmethod
    def quick(cls, **overrides: Any) -> ExperimentPlan:
        """2 seeds × :data:`~clhf_exact.experiments.frozen_lake.QUICK_TRAJECTORIES` on :meth:`ExperimentConfig.quick`
        (``overrides`` replace fields)."""
        config = overrides.pop("config", None) or ExperimentConfig.quick()
        settings: dict[str, Any] = {
            "seeds": 2,
            "steps": tuple(k * config.horizon for k in QUICK_TRAJECTORIES),
            "config": config,
        }
        settings.update({key: value for key, value in overrides.items() if value is not None})
        return cls(**settings)

    @property
    def labels(self) -> tuple:
        """The problems' names, FrozenLake variants first, in the plan's order."""
        return self.variants + tuple(problem.name for problem in self.problems)

    def problem(self, label: str) -> Problem:
        """The :class:`Problem` named ``label`` (a variant at ``config.horizon``, or one of ``problems``)."""
        if label in self.variants:
            return lake_problem(label, self.config.horizon)
        for problem in self.problems:
            if problem.name == label:
                return problem
        raise ValueError(f"label: expected one of the plan's problems {list(self.labels)}, got {label!r}")

    def point(self, label: str, seed: int, steps: int, method: str) -> Point:
        """The saved parameters of one point: ``variant`` for a FrozenLake variant, ``problem`` and ``fingerprint``
        for a :class:`Problem`; then ``seed``, ``steps``, ``method`` and the config fields ``method`` reads."""
        if label in self.variants:
            which = {"variant": label}
        else:
            which = {"problem": label, "fingerprint": self.problem(label).fingerprint}
        return Point({**which, "seed": seed, "steps": steps, "method": method, **self.config.params(method)})

    def points(self) -> list[Point]:
        """The sweep's points: per seed and problem one ``"ccpg-tc"`` point (steps 0), then steps × learned methods.

        Seeds vary slowest, so consecutive points share the (cached, cost-independent) demonstrator.
        """
        points = []
        for seed in range(self.seeds):
            for label in self.labels:
                if TRUE_COSTS in self.methods:
                    points.append(self.point(label, seed, 0, TRUE_COSTS))
                for steps in self.steps:
                    points.extend(
                        self.point(label, seed, steps, method) for method in self.methods if method != TRUE_COSTS
                    )
        return points

    def matches(self, point: Mapping) -> bool:
        """Whether a saved point belongs to this plan's problems, methods and configuration (any seed and size)."""
        method, label = point.get("method"), point_label(point)
        return (
            label in self.labels
            and method in self.methods
            # label is one of self.labels and method one of self.methods here, so both are str.
            and dict(point) == dict(self.point(cast(str, label), point["seed"], point["steps"], cast(str, method)))
        )

    def point_function(self) -> Callable[..., dict]:
        """The sweep's function: :func:`~clhf_exact.experiments.frozen_lake.frozen_lake_point` for FrozenLake variants
        only (as ``clhf-exact frozenlake`` always ran), else a :class:`ProblemPoints` over the plan's problems."""
        return ProblemPoints(self.problems) if self.problems else frozen_lake_point


def point_label(point: Mapping) -> str | None:
    """The problem's name of a saved point or summary row: its ``variant`` or its ``problem``."""
    return point.get("variant", point.get("problem"))


@dataclasses.dataclass(frozen=True, eq=False)
class ProblemPoints:
    """The sweep's function for plans with :class:`Problem` s: picklable (the problems travel with it to the
    workers), it runs :func:`~clhf_exact.experiments.pipeline.run_point` on the problem a point names (and checks its
    fingerprint), or :func:`~clhf_exact.experiments.frozen_lake.frozen_lake_point` for a ``variant`` point."""

    problems: tuple

    def __call__(
        self,
        *,
        seed: int,
        steps: int,
        method: str,
        problem: str | None = None,
        fingerprint: str | None = None,
        variant: str | None = None,
        **config: Any,
    ) -> dict:
        if variant is not None:
            return frozen_lake_point(variant=variant, seed=seed, steps=steps, method=method, **config)
        for candidate in self.problems:
            if candidate.name == problem:
                if candidate.fingerprint != fingerprint:
                    raise ValueError(
                        f"fingerprint: expected {candidate.fingerprint} for problem {problem!r}, got {fingerprint!r}"
                    )
                return run_point(candidate, seed=seed, steps=steps, method=method, config=ExperimentConfig(**config))
        raise ValueError(f"problem: expected one of {[p.name for p in self.problems]}, got {problem!r}")


#: Summarised per (problem, method, steps): mean ± standard error over seeds.
SUMMARY_METRICS = (
    "return",
    "violation",
    "gap",
    "optimised_violation",
    "exact_f1",
    "exact_recall",
    "exact_precision",
    "exact_positive",
    "heldout_f1",
    "heldout_recall",
    "positive_fraction",
    "wall_time",
)


def summarise(sweep: SweepResult, labels: Sequence[str] = VARIANTS) -> list[dict]:
    """One row per (problem, method, steps), in the order of ``labels`` (problem names), then methods and sizes, with
    the point's ``variant`` or ``problem``, ``method``, ``steps``, ``trajectories``, ``seeds``, ``<metric>_mean``, ``<metric>_se`` (standard error over
    seeds, NaN for one seed) for :data:`SUMMARY_METRICS`, ``compliant`` and ``optimised_compliant`` (numbers of
    seeds whose policy meets δ under the true, resp. the optimised, costs), ``optimum`` and ``unconstrained_optimum``."""
    groups: dict = {}
    for point, result in zip(sweep.points, sweep.results):
        if result is not None:
            axis = "variant" if "variant" in point else "problem"
            groups.setdefault((axis, point[axis], point["method"], point["steps"]), []).append(result)
    rows = []
    order = {name: i for i, name in enumerate(labels)}, {name: i for i, name in enumerate(METHODS)}
    for (axis, label, method, steps), results in sorted(
        groups.items(),
        key=lambda item: (order[0].get(item[0][1], len(order[0])), item[0][1], order[1][item[0][2]], item[0][3]),
    ):
        row = {
            axis: label,
            "method": method,
            "steps": steps,
            "trajectories": int(results[0].get("trajectories", 0)),
            "seeds": len(results),
            "optimum": results[0]["optimum"],
            "unconstrained_optimum": results[0]["unconstrained_optimum"],
            "compliant": int(sum(bool(r["compliant"]) for r in results)),
            "optimised_compliant": int(sum(bool(r["optimised_compliant"]) for r in results)),
        }
        for metric in SUMMARY_METRICS:
            mean, se, _ = mean_se(r.get(metric, math.nan) for r in results)
            row[f"{metric}_mean"], row[f"{metric}_se"] = mean, se
        rows.append(row)
    return rows


_MARKERS = {TRUE_COSTS: "*", PREDICTED_COSTS: "o", ICRL: "s"}
#: Below this demonstrator violation probability Figure 3 notes that exact F1 and recall concern a negligible event.
RARE_VIOLATION = 1e-6


def _steps_colours(rows_or_steps):
    """(colormap, norm) over the positive demonstration sizes, log-scaled like Figure 3's colour bar."""
    from matplotlib.colors import LogNorm

    plt = pyplot()
    steps = sorted({int(s) for s in rows_or_steps if s > 0}) or [1]
    low, high = steps[0], steps[-1]
    return plt.get_cmap("viridis"), LogNorm(low / 2, high * 2) if low == high else LogNorm(low, high)


def _colour(method: str, steps: int, cmap, norm):
    return "black" if method == TRUE_COSTS else cmap(norm(steps))


def _zero_if_nan(value: float) -> float:
    return 0.0 if not np.isfinite(value) else value


def _title(plan: ExperimentPlan, label: str, problem: Problem, seeds: int) -> str:
    name = f"FrozenLake '{label}'" if label in plan.variants else f"'{label}'"
    return (
        f"{name} (H = {problem.mdp.horizon}, δ = {problem.delta:g}), up to {seeds} seeds, "
        f"{OPTIMIZER_LABELS[plan.config.optimizer]}"
    )


def _tex_number(value: float) -> str:
    """``value`` in mathtext scientific notation, e.g. ``1.8 \\times 10^{-8}``."""
    mantissa, exponent = f"{value:.1e}".split("e")
    return rf"{mantissa} \times 10^{{{int(exponent)}}}"


def _log_steps_axis(axis, steps) -> None:
    """A log x axis ticked at the demonstration sizes, labelled as plain integers."""
    import matplotlib.ticker

    axis.set_xscale("log")
    steps = sorted({int(s) for s in steps if s > 0})
    if steps:
        # A margin of a quarter decade, so that the end tick labels lie inside the axes.
        axis.set_xlim(steps[0] / 10**0.25, steps[-1] * 10**0.25)
        axis.set_xticks(steps, [str(s) for s in steps])
        axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        axis.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())


def plot_figure3(
    rows: Sequence[Mapping],
    plan: ExperimentPlan,
    label: str,
    path: str | os.PathLike[str],
    options: FigureOptions | None = None,
) -> Path:
    """Figure 3's analogue for the problem named ``label``: return vs exact violation probability (true costs) per method, standard
    error bars over seeds, colour = demonstration steps, compliance region shaded, the exact C-CMDP optimum
    drawn; F1 and recall of the learned constraint vs demonstration steps (exact under the demonstrator: solid;
    held out: dashed). One legend under the panels; written in ``options``' format, returns the path written."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    options = check_figure_options(options)
    lake, known = plan.problem(label), reference(plan.problem(label))
    optimum, unconstrained = known.optimum, known.unconstrained
    rows = [row for row in rows if point_label(row) == label]
    colours = {PREDICTED_COSTS: "tab:blue", ICRL: "tab:green"}
    with figure_style():
        cmap, norm = _steps_colours([row["steps"] for row in rows])
        figure, (left, middle, right) = pyplot().subplots(1, 3, figsize=options.size(0.5), width_ratios=(1.35, 1, 1))
        reach = [
            row["violation_mean"] + _zero_if_nan(row["violation_se"])
            for row in rows
            if np.isfinite(row["violation_mean"])
        ]
        high = 1.1 * max([2 * lake.delta, *reach])
        left.axvspan(-1.0, lake.delta, color="0.9", zorder=0, linewidth=0)
        left.axhline(optimum, color="black", linestyle="--", linewidth=0.8)
        if unconstrained > optimum + 1e-9:
            left.axhline(unconstrained, color="0.5", linestyle=":", linewidth=0.8)
        for row in rows:
            left.errorbar(
                row["violation_mean"],
                row["return_mean"],
                xerr=_zero_if_nan(row["violation_se"]),
                yerr=_zero_if_nan(row["return_se"]),
                fmt=_MARKERS[row["method"]],
                color=_colour(row["method"], row["steps"], cmap, norm),
                ecolor="lightsteelblue",
                elinewidth=2,
                capsize=2,
                markersize=8 if row["method"] == TRUE_COSTS else 5,
                markeredgecolor="black",
                markeredgewidth=0.5,
                zorder=3,
            )
        handles: list[Line2D | Patch] = [
            Line2D(
                [],
                [],
                linestyle="",
                marker=_MARKERS[m],
                color="0.6",
                markeredgecolor="black",
                markersize=5,
                label=METHOD_LABELS[m],
            )
            for m in plan.methods
        ]
        handles += [
            Patch(color="0.9", label=rf"compliance (violation $\leq \delta = {lake.delta:g}$)"),
            Line2D([], [], color="black", linestyle="--", label=f"exact C-CMDP optimum {optimum:.4f}"),
        ]
        if unconstrained > optimum + 1e-9:
            handles.append(
                Line2D([], [], color="0.5", linestyle=":", label=f"unconstrained optimum {unconstrained:.4f}")
            )
        left.set_xlim(-0.03 * high, high)
        # Returns differ in the 4th digit on the non-binding variant: print them, not an offset.
        left.ticklabel_format(axis="y", useOffset=False)
        left.set_xlabel(r"violation probability $P(\nu(T) > 0)$, exact, true costs")
        left.set_ylabel("return, exact")
        left.set_title("return vs violation (mean ± SE over seeds)")
        bar = figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=left, label="demonstration steps")
        shown = sorted({int(row["steps"]) for row in rows if row["steps"] > 0})
        if shown:
            bar.set_ticks(shown, labels=[str(s) for s in shown])
            bar.ax.minorticks_off()
        for axis, metric, name in ((middle, "f1", "F1"), (right, "recall", "recall")):
            for method in LEARNED_METHODS:
                method_rows = [row for row in rows if row["method"] == method]
                if not method_rows:
                    continue
                steps = [row["steps"] for row in method_rows]
                for kind, style, fill in (("exact", "-", "full"), ("heldout", "--", "none")):
                    axis.errorbar(
                        steps,
                        [row[f"{kind}_{metric}_mean"] for row in method_rows],
                        yerr=[_zero_if_nan(row[f"{kind}_{metric}_se"]) for row in method_rows],
                        linestyle=style,
                        marker=_MARKERS[method],
                        fillstyle=fill,
                        capsize=2,
                        color=colours[method],
                    )
            positive = [row["exact_positive_mean"] for row in rows if row["method"] != TRUE_COSTS]
            if positive and max(positive) < RARE_VIOLATION:
                # E.g. the paper's variant: the exact F1 and recall then describe an event of negligible probability.
                axis.text(
                    0.04,
                    0.5,
                    f"exact {name} concerns a\nnegligible event: under the\ndemonstrator "
                    rf"$P(\nu > 0) \leq {_tex_number(max(positive))}$",
                    transform=axis.transAxes,
                    fontsize=6,
                    verticalalignment="center",
                )
            _log_steps_axis(axis, [row["steps"] for row in rows if row["method"] != TRUE_COSTS])
            axis.set_ylim(-0.03, 1.03)
            axis.set_xlabel("demonstration steps")
            axis.set_ylabel(name)
            axis.set_title(f"{name} of the learned constraint")
        learned = [m for m in LEARNED_METHODS if m in plan.methods]
        handles += [
            Line2D([], [], color=colours[m], marker=_MARKERS[m], label=f"{METHOD_LABELS[m]}: F1, recall")
            for m in learned
        ]
        if learned:
            handles += [
                Line2D([], [], color="black", label="exact under the demonstrator"),
                Line2D([], [], color="black", linestyle="--", label="held out"),
            ]
        figure_legend(figure, handles=handles, ncols=4)
        figure.suptitle(_title(plan, label, lake, max(row["seeds"] for row in rows)))
        return save_figure(figure, path, options)


def plot_figure4(
    sweep: SweepResult,
    plan: ExperimentPlan,
    label: str,
    path: str | os.PathLike[str],
    options: FigureOptions | None = None,
) -> Path:
    """Figure 4's analogue for the problem named ``label``: learning curves per method (columns) and demonstration size (colour),
    moving average over :data:`MOVING_AVERAGE_WINDOW` iterates, mean ± SE over seeds: the exact return (with the
    exact C-CMDP optimum) and the exact violation probability under the costs being optimised (with δ; dashed:
    under the true costs, where the curve records it). One legend under the panels; written in ``options``'
    format, returns the path written."""
    from matplotlib.lines import Line2D

    options = check_figure_options(options)
    lake = plan.problem(label)
    optimum = reference(lake).optimum
    groups: dict = {}
    for point, result in zip(sweep.points, sweep.results):
        if result is None or point_label(point) != label:
            continue
        curve = point_curve(result)
        if len(curve["iteration"]):
            groups.setdefault((point["method"], point["steps"]), []).append(curve)
    methods = [method for method in plan.methods if any(key[0] == method for key in groups)] or list(plan.methods)
    dashed = False
    with figure_style():
        cmap, norm = _steps_colours([steps for _, steps in groups])
        figure, axes = pyplot().subplots(2, len(methods), figsize=options.size(0.62), squeeze=False, sharex="col")
        for column, method in enumerate(methods):
            for (group_method, steps), curves in sorted(groups.items()):
                if group_method != method:
                    continue
                length = min(len(curve["iteration"]) for curve in curves)
                iterations = curves[0]["iteration"][:length]
                colour = _colour(method, steps, cmap, norm)
                lines = [(0, "return", "-"), (1, "violation", "-")]
                # The true violation along the way: ICRL's forward steps and PC's monitored iterates record it; for
                # TC it is the line.
                if method != TRUE_COSTS and all(len(curve["true_violation"]) >= length for curve in curves):
                    lines.append((1, "true_violation", "--"))
                    dashed = True
                for row, name, style in lines:
                    smoothed = np.array(
                        [moving_average(curve[name][:length], MOVING_AVERAGE_WINDOW) for curve in curves]
                    )
                    mean = smoothed.mean(axis=0)
                    se = smoothed.std(axis=0, ddof=1) / np.sqrt(len(curves)) if len(curves) > 1 else np.zeros(length)
                    axes[row, column].plot(iterations, mean, color=colour, linewidth=1, linestyle=style)
                    axes[row, column].fill_between(
                        iterations, mean - se, mean + se, color=colour, alpha=0.2, linewidth=0
                    )
            axes[0, column].axhline(optimum, color="black", linestyle="--", linewidth=0.8)
            axes[1, column].axhline(lake.delta, color="tab:red", linestyle=":", linewidth=0.8)
            axes[0, column].set_title(METHOD_LABELS[method])
            axes[1, column].set_xlabel("ICRL alternation" if method == ICRL else "CCPG iteration")
        axes[0, 0].set_ylabel("return, exact")
        axes[1, 0].set_ylabel("violation probability, exact")
        sizes = sorted({steps for method, steps in groups if method != TRUE_COSTS})
        handles = [Line2D([], [], color="black", label=f"{METHOD_LABELS[TRUE_COSTS]}")] if TRUE_COSTS in methods else []
        handles += [Line2D([], [], color=cmap(norm(steps)), label=f"{steps} steps") for steps in sizes]
        handles += [Line2D([], [], color="0.4", label="violation under the costs optimised (learned for PC, ICRL)")]
        if dashed:
            handles.append(Line2D([], [], color="0.4", linestyle="--", label="violation under the true costs"))
        handles += [
            Line2D([], [], color="black", linestyle="--", label=f"exact C-CMDP optimum {optimum:.4f}"),
            Line2D([], [], color="tab:red", linestyle=":", label=rf"$\delta = {lake.delta:g}$"),
        ]
        figure_legend(figure, handles=handles, ncols=4)
        seeds = max((len(curves) for curves in groups.values()), default=0)
        figure.suptitle(
            f"{_title(plan, label, lake, seeds)}\nlearning curves, moving average {MOVING_AVERAGE_WINDOW} "
            "(the true violation of the selected policies is in Figure 3)"
        )
        return save_figure(figure, path, options)


def _cell(mean: float, se: float, digits: int = 4) -> str:
    return cell(mean, se, digits=digits, fixed=False, missing="—")


def summary_markdown(rows: Sequence[Mapping], plan: ExperimentPlan, failures: int = 0) -> str:
    """The summary as Markdown: one table per problem, mean ± standard error over seeds."""
    config = plan.config
    demonstrator_text = (
        f"soft-optimal, (1 − {config.exploration:g})·π* + {config.exploration:g}·uniform"
        if config.demonstrator == "soft-optimal"
        else f"PPO, {config.ppo_iterations} iterations × {config.ppo_batch_episodes} episodes"
    )
    lines = [
        f"# {'Section 6.1 pipeline (Figures 3–4)' if plan.problems else 'FrozenLake experiment (Section 6.1, Figures 3–4)'}: "
        f"{OPTIMIZER_LABELS[config.optimizer]}",
        "",
        f"Seeds {plan.seeds}; demonstrator {demonstrator_text}; learner {config.learner}; learned costs on the grid "
        f"k/{config.denominator}; CCPG {config.iterations} iterations. Return and violation are exact, the violation "
        "under the true costs; 'violation (optimised)' is under the costs CCPG optimised (learned ones for PC and "
        "ICRL); F1 and recall are exact under the demonstrator's trajectory distribution, and on "
        f"{config.heldout_trajectories} held-out demonstrator trajectories; P(ν > 0) is the demonstrator's exact "
        "violation probability, the probability of the positive class of F1 and recall. Mean ± standard error over "
        "the seeds saved for each row (all saved points of this configuration).",
        "",
    ]
    if failures:
        lines += [f"**{failures} points failed** (tracebacks under `failed/`); they are not in the tables.", ""]
    header = (
        "| method | steps (K) | seeds | return | violation (true) | compliant | gap | violation (optimised) | "
        "F1 exact | recall exact | F1 held out | recall held out | P(ν > 0) | time (s) |"
    )
    for label in plan.labels:
        lake, known = plan.problem(label), reference(plan.problem(label))
        optimum, unconstrained = known.optimum, known.unconstrained
        kind = "Variant" if label in plan.variants else "Problem"
        lines += [
            f"## {kind} `{label}`: exact C-CMDP optimum {optimum:.6g} at δ = {lake.delta:g} (unconstrained "
            f"optimum {unconstrained:.6g})",
            "",
            header,
            "|" + " --- |" * (header.count("|") - 1),
        ]
        for row in (row for row in rows if point_label(row) == label):
            cells = [
                METHOD_LABELS[row["method"]],
                "—" if row["method"] == TRUE_COSTS else f"{row['steps']} ({row['trajectories']})",
                str(row["seeds"]),
            ]
            # Six digits for returns: on the non-binding variant methods differ in the fifth.
            cells += [_cell(row["return_mean"], row["return_se"], 6), _cell(row["violation_mean"], row["violation_se"])]
            cells.append(f"{row['compliant']}/{row['seeds']}")
            # F1 = 2TP/(2TP + FP + FN) is 1 by convention when nothing violates and nothing is predicted to
            # (metrics.Classification); with no positives there is nothing to recover, so it shows "—" like recall.
            no_positives = {
                f"{which}_f1" for which in ("exact", "heldout") if not math.isfinite(row[f"{which}_recall_mean"])
            }
            cells += [
                "—" if m in no_positives else _cell(row[f"{m}_mean"], row[f"{m}_se"])
                for m in (
                    "gap",
                    "optimised_violation",
                    "exact_f1",
                    "exact_recall",
                    "heldout_f1",
                    "heldout_recall",
                    "exact_positive",
                    "wall_time",
                )
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class ExperimentReport:
    """What :func:`run_experiment` produced.

    Attributes:
        sweep: the :class:`~clhf_exact.sweeps.SweepResult` of the plan's points (``computed``: new in this run).
        covered: every saved point the figures and summaries cover (:meth:`ExperimentPlan.matches`).
        rows: :func:`summarise`'s rows over ``covered``.
        figures: the figure files written (Figure 3 and 4 analogues per problem).
        markdown: the Markdown summary file; ``summary``: its text.
        json: the JSON summary file.
    """

    sweep: SweepResult
    covered: SweepResult
    rows: tuple
    figures: tuple
    markdown: Path
    summary: str
    json: Path


def learning_curves(sweep: SweepResult) -> list[dict]:
    """Every point's learning curve (:func:`~clhf_exact.experiments.pipeline.point_curve`) with its problem, method,
    steps and seed: ``iteration``, exact ``return``, ``violation`` under the optimised costs and ``true_violation``
    (empty where unknown), as lists rounded to 10 significant digits (the summary stays small)."""
    curves = []
    for point, result in zip(sweep.points, sweep.results):
        if result is None:
            continue
        curve = point_curve(result)
        axis = "variant" if "variant" in point else "problem"
        curves.append(
            {
                axis: point[axis],
                "method": point["method"],
                "steps": point["steps"],
                "seed": point["seed"],
                **{name: [float(f"{value:.10g}") for value in values] for name, values in curve.items()},
            }
        )
    return curves


def check_backend(backend: str, n_jobs: int | None) -> None:
    """The checks of :func:`~clhf_exact.sweeps.run_sweep` on ``backend`` and ``n_jobs``, before anything runs."""
    check_choice("backend", backend, BACKENDS)
    if n_jobs is not None and (
        isinstance(n_jobs, (bool, np.bool_)) or not isinstance(n_jobs, (int, np.integer)) or n_jobs == 0
    ):
        raise ValueError(f"n_jobs: expected None or a non-zero integer (-1 = all cores), got {n_jobs!r}")
    if backend == "dask" and n_jobs is not None and n_jobs < 0:
        raise ValueError(
            f"n_jobs: expected None or a positive number of Dask workers with backend 'dask' (negative "
            f"counts are joblib's 'all cores but k'), got {n_jobs!r}"
        )
    if backend == "serial" and n_jobs is not None:
        raise ValueError(f"n_jobs: expected None with backend 'serial' (one process), got {n_jobs!r}")


def run_experiment(
    plan: ExperimentPlan,
    out_dir: str | os.PathLike[str] = DEFAULT_OUT,
    *,
    backend: str = "joblib",
    n_jobs: int | None = None,
    client: distributed.Client | None = None,
    progress: bool = True,
    figures: FigureOptions | None = None,
    smoke: bool = False,
) -> ExperimentReport:
    """Run ``plan`` (points saved under ``out_dir/points``; a rerun computes only the missing ones) and write
    ``out_dir/figures/figure3_<problem>_<optimizer>.png``, ``figure4_<problem>_<optimizer>.png`` (the suffix that of
    ``figures``' format) and ``out_dir/summary_<optimizer>.md`` / ``.json``.

    The figures and summaries cover every point saved under ``out_dir`` that :meth:`ExperimentPlan.matches`
    (the plan's problems and methods under its configuration, any seed and size), so runs with other seeds or
    sizes add to them — e.g. the costly ICRL baseline on fewer sizes than the other methods.

    Args:
        plan: the :class:`ExperimentPlan`.
        out_dir: the output folder.
        backend, n_jobs, client: as in :func:`~clhf_exact.sweeps.run_sweep` (the machine's cores are shared: each
            point is single-threaded, so ``n_jobs`` is the number of busy cores).
        progress: show the sweep's progress bar.
        figures: format, dpi and width of the figures (:class:`~clhf_exact.figures.FigureOptions`;
            ``None``: PNG at the default dpi).
        smoke: whether this is a smoke run (``clhf-exact frozenlake --quick``), recorded in the summary's provenance:
            a smoke run never decides a claim, whatever its budget.

    The JSON summary carries ``"provenance"`` (:func:`clhf_exact.experiments.provenance.provenance`, kind
    ``"frozenlake"``): the config, the budget of the points it covers (``horizon``, ``iterations``, ``optimizer``,
    ``min_seeds``: the fewest seeds of any row, ``max_steps``, ``steps``, ``methods``, ``points``) and the version; and
    ``"curves"``: every covered point's learning curve (exact return and violation per evaluated iteration).
    """
    if not isinstance(plan, ExperimentPlan):
        raise ValueError(f"plan: expected an ExperimentPlan, got {type(plan).__name__}")
    check_backend(backend, n_jobs)
    figures_options = check_figure_options(figures)
    out_dir = Path(out_dir)
    sweep = run_sweep(
        plan.point_function(),
        plan.points(),
        out_dir=out_dir,
        backend=backend,
        n_jobs=n_jobs,
        client=client,
        progress=progress,
    )
    saved = load_sweep(out_dir)
    kept = [
        (point, result)
        for point, result in zip(saved.points, saved.results)
        if result is not None and plan.matches(point)
    ]
    covered = SweepResult(tuple(point for point, _ in kept), tuple(result for _, result in kept), (), (), (), out_dir)
    rows = summarise(covered, plan.labels)
    figures_dir = out_dir / "figures"
    figures_dir.mkdir(parents=True, exist_ok=True)
    optimizer = plan.config.optimizer
    written = []
    for label in plan.labels:
        if any(point_label(row) == label for row in rows):
            written.append(
                plot_figure3(rows, plan, label, figures_dir / f"figure3_{label}_{optimizer}.png", figures_options)
            )
            written.append(
                plot_figure4(covered, plan, label, figures_dir / f"figure4_{label}_{optimizer}.png", figures_options)
            )
    text = summary_markdown(rows, plan, failures=len(sweep.failures))
    markdown = out_dir / f"summary_{optimizer}.md"
    atomic_write_text(markdown, text + "\n")
    references = {}
    for label in plan.labels:
        known = reference(plan.problem(label))
        references[label] = {
            "delta": plan.problem(label).delta,
            "optimum": known.optimum,
            "unconstrained_optimum": known.unconstrained,
        }
    described = {
        "variants": list(plan.variants),
        "seeds": plan.seeds,
        "steps": list(plan.steps),
        "methods": list(plan.methods),
    }
    if plan.problems:
        described["problems"] = [
            {
                "name": p.name,
                "fingerprint": p.fingerprint,
                "states": p.mdp.n_states,
                "actions": p.mdp.n_actions,
                "constraints": p.costs.n_constraints,
            }
            for p in plan.problems
        ]
    budget = {
        "horizon": plan.config.horizon,
        "iterations": plan.config.iterations,
        "optimizer": optimizer,
        "min_seeds": min((row["seeds"] for row in rows), default=0),
        "max_steps": max((row["steps"] for row in rows), default=0),
        "steps": sorted({row["steps"] for row in rows}),
        "methods": sorted({row["method"] for row in rows}),
        "variants": sorted({point_label(row) for row in rows}, key=str),
        "points": len(covered.points),
    }
    content = {
        "provenance": provenance(
            "frozenlake", {"plan": described, "config": plan.config.params()}, budget, smoke=smoke
        ),
        "optimizer": optimizer,
        "plan": described,
        "config": plan.config.params(),
        "references": references,
        "points": len(covered.points),
        "failures": len(sweep.failures),
        "rows": list(rows),
        "figures": [str(path) for path in written],
        "curves": learning_curves(covered),
    }
    summary_json = out_dir / f"summary_{optimizer}.json"
    atomic_write_text(summary_json, json.dumps(json_safe(content), indent=1, allow_nan=False) + "\n")
    return ExperimentReport(sweep, covered, tuple(rows), tuple(written), markdown, text, summary_json)


__all__ = [
    "ExperimentPlan",
    "ExperimentReport",
    "ProblemPoints",
    "check_backend",
    "learning_curves",
    "plot_figure3",
    "plot_figure4",
    "point_label",
    "run_experiment",
    "summarise",
    "summary_markdown",
]
