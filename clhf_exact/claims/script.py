"""The command line shared by the scripts in `paper_checks/`: run one claim's check and print its verdict."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from clhf_exact._arguments import non_negative_int, output_folder
from clhf_exact.claims.base import CheckConfig
from clhf_exact.claims.report import run_claim


def main(claim: str) -> None:
    os.environ.setdefault("MPLBACKEND", "Agg")
    parser = argparse.ArgumentParser(description=f"Check {claim} of the paper.")
    parser.add_argument("--full", action="store_true")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    parser.add_argument("--out", default=None, type=output_folder, help="folder for figures")
    args = parser.parse_args()
    result = run_claim(claim, CheckConfig(full=args.full, seed=args.seed, out_dir=Path(args.out) if args.out else None))
    print(f"{result.claim}: {result.verdict}\n  claim: {result.statement}\n  evidence: {result.evidence}")
    for correction in result.corrections:
        print(
            f"  correction ({correction.location}):\n    issue: {correction.issue}\n    corrected: {correction.corrected}\n"
            f"    [{'verified' if correction.verified else 'NOT verified'}: {correction.evidence}]"
        )
    for figure in result.figures:
        print(f"  figure: {Path(args.out) / figure}")
