"""The `clhf-exact` command line.

Every argument is checked before any work starts, and a bad one ends the command with argparse's usage message
and exit code 2 (no traceback): seeds are integers >= 0, counts integers >= 1, lists parse, and each output folder
(``--out``, ``--data-dir``) is a directory that can be created and written, proven by creating it and writing a
temporary file into it at parse time (and removing both again, so that a rejected command leaves nothing behind).
The options of the ``safety-gym`` subcommands are built in :mod:`clhf_exact.experiments.safety_gym_cli`; their output
folders and ``--n-jobs`` get the same argument types here (:func:`_checked_everywhere`), the rest is checked by
their configurations before anything runs.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from clhf_exact._arguments import (
    add_figure_options,
    comma_names,
    comma_positive_ints,
    existing_folder,
    figure_options,
    non_negative_int,
    nonzero_int,
    output_folder,
    positive_int,
)

if TYPE_CHECKING:
    from clhf_exact.claims.base import ClaimResult

#: Argument types given to an option of this name in every subcommand (also those built elsewhere).
_TYPES_EVERYWHERE = {"out": output_folder, "data_dir": output_folder, "n_jobs": nonzero_int}


def _checked_everywhere(parser: argparse.ArgumentParser) -> None:
    """Give the options named in :data:`_TYPES_EVERYWHERE` of ``parser`` and its subcommands their checked type."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for subparser in dict.fromkeys(action.choices.values()):
                _checked_everywhere(subparser)
        elif action.dest in _TYPES_EVERYWHERE and action.type in (None, str, int):
            action.type = _TYPES_EVERYWHERE[action.dest]


#: Verdicts that make ``clhf-exact check --strict`` fail, and its exit code then (1 is kept for a check that raised).
STRICT_FAILURES = ("refuted", "inconclusive")
STRICT_EXIT_CODE = 3
#: Exit code of ``clhf-exact check --expect RESULTS.json`` when a verdict differs from the pinned one (or a claim is
#: missing or new).
EXPECT_EXIT_CODE = 4


def expected_results(text: str) -> dict[str, str]:
    """An argparse type for ``--expect``: a previous ``results.json`` of `clhf-exact check`, read as strict JSON
    (no bare NaN or Infinity) with a ``claims`` list of objects each with a ``claim`` name (once) and a known
    ``verdict``; returns ``{claim: verdict}`` in the file's order."""
    import json

    from clhf_exact.claims.base import VERDICTS

    def refuse(constant: str):
        raise ValueError(f"{constant} is not strict JSON")

    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(
            f"expected an existing results.json file, got {text!r}"
            + (", which is a folder" if path.is_dir() else ", which does not exist")
        )
    try:
        content = json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise argparse.ArgumentTypeError(f"expected a strict JSON results.json, got {text!r}: {error}") from None
    claims = content.get("claims") if isinstance(content, dict) else None
    if not isinstance(claims, list):
        raise argparse.ArgumentTypeError(
            f"expected a results.json with a 'claims' list (written by clhf-exact check), got {text!r} without one"
        )
    verdicts: dict[str, str] = {}
    for index, entry in enumerate(claims):
        claim = entry.get("claim") if isinstance(entry, dict) else None
        verdict = entry.get("verdict") if isinstance(entry, dict) else None
        if not isinstance(claim, str) or not claim or verdict not in VERDICTS or claim in verdicts:
            raise argparse.ArgumentTypeError(
                f"expected claims[{index}] of {text!r} to be an object with a new 'claim' name and a 'verdict' in "
                f"{VERDICTS}, got {entry!r:.200}"
            )
        verdicts[claim] = verdict
    return verdicts


def verdict_differences(expected: dict[str, str], results: Iterable[ClaimResult]) -> list[str]:
    """The differences between the pinned verdicts ``expected`` (``{claim: verdict}``) and ``results`` (claim
    results of this run), one line each: a changed verdict, a claim missing from this run, a claim new in it."""
    got = {result.claim: result.verdict for result in results}
    lines = [
        f"{claim}: expected {verdict}, got {got[claim]}"
        for claim, verdict in expected.items()
        if claim in got and got[claim] != verdict
    ]
    lines += [
        f"{claim}: expected {verdict}, missing from this run" for claim, verdict in expected.items() if claim not in got
    ]
    lines += [
        f"{claim}: new in this run (got {verdict}), not in the expected results"
        for claim, verdict in got.items()
        if claim not in expected
    ]
    return lines


def _check(args: argparse.Namespace) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from clhf_exact.claims import CheckConfig, format_table, run_all, write_report

    config = CheckConfig(
        full=args.full,
        seed=args.seed,
        out_dir=Path(args.out),
        figures=figure_options(args),
        results=None if args.results is None else tuple(args.results),
    )
    results, errors = run_all(config, progress=not args.no_progress)
    print(format_table(results))
    report, data = write_report(results, config)
    print(f"\nreport: {report}\nnumbers: {data}")
    if errors:
        print(f"checks that raised an error: {', '.join(errors)}", file=sys.stderr)
        return 1
    if args.expect is not None:
        differences = verdict_differences(args.expect, results)
        if differences:
            print(
                f"--expect: {len(differences)} difference(s) from the expected verdicts:\n"
                + "\n".join(f"  {line}" for line in differences),
                file=sys.stderr,
            )
            return EXPECT_EXIT_CODE
        print(f"--expect: all {len(results)} verdicts as expected")
        return 0
    failing = [f"{result.claim} ({result.verdict})" for result in results if result.verdict in STRICT_FAILURES]
    if args.strict and failing:
        print(f"--strict: {len(failing)} claim(s) refuted or inconclusive: {', '.join(failing)}", file=sys.stderr)
        return STRICT_EXIT_CODE
    return 0


def _frozenlake(args: argparse.Namespace) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from clhf_exact.experiments import plan as experiment

    try:
        variants = experiment.VARIANTS if args.variant == "both" else (args.variant,)
        overrides = {
            key: value
            for key, value in (
                ("optimizer", args.optimizer),
                ("demonstrator", args.demonstrator),
                ("learner", args.learner),
                ("denominator", args.denominator),
                ("iterations", args.iterations),
            )
            if value is not None
        }
        config = (experiment.ExperimentConfig.quick if args.quick else experiment.ExperimentConfig)(**overrides)
        settings = {
            "variants": variants,
            "config": config,
            "methods": experiment.METHODS if args.methods is None else args.methods,
            "seeds": args.seeds,
            "steps": args.steps,
        }
        plan = (
            experiment.ExperimentPlan.quick(**settings)
            if args.quick
            else experiment.ExperimentPlan(**{k: v for k, v in settings.items() if v is not None})
        )
        experiment.check_backend(args.backend, args.n_jobs)
    except ValueError as error:
        args.parser.error(str(error))
    print(
        f"FrozenLake experiment: variants {', '.join(plan.variants)}; methods {', '.join(plan.methods)}; "
        f"{plan.seeds} seeds; steps {', '.join(map(str, plan.steps))}; optimizer {config.optimizer}; "
        f"{len(plan.points())} points -> {args.out}"
    )
    report = experiment.run_experiment(
        plan,
        args.out,
        backend=args.backend,
        n_jobs=args.n_jobs,
        progress=not args.no_progress,
        figures=figure_options(args),
        smoke=args.quick,
    )
    print(report.summary)
    print(
        f"computed {len(report.sweep.computed)} points, reused {len(report.sweep.reused)}; the figures and summary "
        f"cover {len(report.covered.points)} saved points of this configuration"
    )
    print("figures:\n" + "\n".join(f"  {path}" for path in report.figures))
    print(f"summary: {report.markdown}\nnumbers: {report.json}")
    if report.sweep.failures:
        print(f"{len(report.sweep.failures)} points failed; first: {report.sweep.failures[0].message}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="clhf-exact", description="Exact analytical toolkit for constraint learning from human feedback."
    )
    from clhf_exact._version import __version__

    parser.add_argument("--version", action="version", version=f"clhf-exact {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser(
        "check",
        help="check every formal claim of the paper and write a report",
        description="Exit code: 0 when every check ran (whatever the verdicts), 1 if a check raised an error, "
        "2 for a bad argument (a bad --expect file included), "
        f"{STRICT_EXIT_CODE} with --strict if a verdict is refuted or inconclusive, {EXPECT_EXIT_CODE} "
        "with --expect if a verdict differs from the expected one (or a claim is missing or new); with "
        "--expect the pinned verdicts replace --strict's rule, so an expected 'refuted' passes.",
    )
    check.add_argument(
        "--out",
        default="clhf-exact-report",
        type=output_folder,
        help="output folder for report.md, results.json and figures",
    )
    check.add_argument(
        "--full",
        action="store_true",
        help="the longer run: more random instances, finer grids, Algorithm 1's "
        "full α × iterations sweep and every duality LP (measured 19 min 54 s on 2 cores, against 48 s "
        "by default)",
    )
    check.add_argument("--seed", type=non_negative_int, default=0, help="seed of every random generator (default 0)")
    check.add_argument(
        "--results",
        metavar="DIR",
        action="append",
        type=existing_folder,
        default=None,
        help="a folder of saved experiment results for the Figure 3–6 rows (repeatable); without it the "
        "experiments' default output folders under the working directory are read. Only runs with "
        "provenance whose budget meets a row's stated minimum decide it; the shipped evidence is "
        "always read too",
    )
    check.add_argument("--no-progress", action="store_true", help="no progress bar")
    check.add_argument(
        "--strict",
        action="store_true",
        help=f"for CI: exit {STRICT_EXIT_CODE} if any verdict is refuted or inconclusive",
    )
    check.add_argument(
        "--expect",
        metavar="RESULTS.json",
        type=expected_results,
        default=None,
        help=f"for CI: pin the verdicts to those of a previous results.json; exit 0 iff every verdict "
        f"equals the pinned one, else list the differences (claim, expected, got; claims missing "
        f"or new) and exit {EXPECT_EXIT_CODE}; the file is checked before any work (exit 2)",
    )
    add_figure_options(check)
    check.set_defaults(handler=_check)

    lake = commands.add_parser(
        "frozenlake",
        help="the FrozenLake experiment of Section 6.1 (Figures 3-4), evaluated exactly",
        description="Demonstrations from an unconstrained agent, labelled by the true costs; CCPG with the true (TC) "
        "or learned (PC, ICRL) constraint; exact return and violation under the true costs; figures and "
        "a summary (mean ± SE over seeds). Saved per point: a rerun resumes.",
    )
    lake.add_argument(
        "--out",
        default="clhf-exact-frozenlake",
        type=output_folder,
        help="output folder (default clhf-exact-frozenlake)",
    )
    lake.add_argument(
        "--variant",
        default="both",
        choices=["paper", "binding", "both"],
        help="FrozenLake variant: as specified, the binding one, or both (default)",
    )
    lake.add_argument(
        "--seeds", type=positive_int, default=None, help="number of seeds 0..N-1 (default 5; 2 with --quick)"
    )
    lake.add_argument(
        "--steps",
        type=comma_positive_ints,
        default=None,
        help="comma-separated demonstration sizes in steps, multiples of H (default "
        "500,1000,2500,5000,10000,25000,50000; 100,200 with --quick)",
    )
    lake.add_argument(
        "--methods",
        type=comma_names,
        default=None,
        help="comma-separated subset of ccpg-tc,ccpg-pc,icrl (default: all three)",
    )
    lake.add_argument(
        "--optimizer",
        default=None,
        choices=["exact", "sampled"],
        help="CCPG: its exact twin (default) or sampled CCPG with PPO",
    )
    lake.add_argument(
        "--demonstrator",
        default=None,
        choices=["soft-optimal", "ppo"],
        help="the unconstrained demonstrator: softened exact optimum (default) or a PPO agent",
    )
    lake.add_argument(
        "--learner",
        default=None,
        choices=["neural", "tabular"],
        help="decision function: the paper's network (default) or convex tabular ERM",
    )
    lake.add_argument(
        "--denominator", type=positive_int, default=None, help="grid k/D of the learned costs (default 4)"
    )
    lake.add_argument(
        "--iterations", type=positive_int, default=None, help="CCPG iterations (default 200; 30 with --quick)"
    )
    lake.add_argument("--backend", default="joblib", choices=["joblib", "dask", "serial"], help="sweep backend")
    lake.add_argument(
        "--n-jobs",
        type=nonzero_int,
        default=None,
        help="parallel workers (joblib/dask; default 1 for joblib, one per core for dask)",
    )
    lake.add_argument("--quick", action="store_true", help="a smoke test: H = 10, short runs, 2 seeds, 2 sizes")
    lake.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_figure_options(lake)
    lake.set_defaults(handler=_frozenlake, parser=lake)

    from clhf_exact.experiments.safety_gym_cli import add_safety_gym_commands

    add_safety_gym_commands(commands)
    _checked_everywhere(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
