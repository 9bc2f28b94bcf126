"""The `clhf-exact` command line."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _check(args: argparse.Namespace) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from clhf_exact.claims import CheckConfig, format_table, run_all, write_report

    config = CheckConfig(full=args.full, seed=args.seed, out_dir=Path(args.out))
    results, errors = run_all(config, progress=not args.no_progress)
    print(format_table(results))
    report, data = write_report(results, config)
    print(f"\nreport: {report}\nnumbers: {data}")
    if errors:
        print(f"checks that raised an error: {', '.join(errors)}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="clhf-exact", description="Exact analytical toolkit for constraint learning from human feedback.")
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser("check", help="check every formal claim of the paper and write a report")
    check.add_argument("--out", default="clhf-exact-report", help="output folder for report.md, results.json and figures")
    check.add_argument("--full", action="store_true", help="the longer run: more random instances, finer grids")
    check.add_argument("--seed", type=int, default=0, help="seed of every random generator (default 0)")
    check.add_argument("--no-progress", action="store_true", help="no progress bar")
    check.set_defaults(handler=_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


if __name__ == "__main__":
    sys.exit(main())
