"""Proposition 3 (Appendix A): trajectory feedback cannot pin down an expected constraint.

Claim: there exist an MDP M and a cost function c_1 such that uncountably many ĉ_1 : S×A×S → [−1, 1] satisfy
Π_E(c_1; M) ⊊ Π_E(ĉ_1; M) although I(Σ_h ĉ_1(s_h, a_h, s_{h+1}) > 0) = ρ(+1|τ) for every valid trajectory τ
(Equation (4), clear trajectory feedback).

Checked on the paper's two-state MDP, symbolically for every p ∈ [0, 1) and with the exact engine on grids;
the verdict and the corrections are the computation's (clhf_exact.claims.proposition_3).
Usage: python paper_checks/proposition_3.py [--full] [--seed N] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from clhf_exact.claims import proposition_3
    from clhf_exact.claims.base import CheckConfig

    parser = argparse.ArgumentParser(description="Check Proposition 3 of the paper.")
    parser.add_argument("--full", action="store_true", help="finer grids of p, ĉ_1 and x")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for figures (written to OUT/figures/)")
    args = parser.parse_args(argv)
    result = proposition_3.run(CheckConfig(full=args.full, seed=args.seed, out_dir=Path(args.out) if args.out else None))
    print(f"{result.claim}: {result.verdict}\n  claim: {result.statement}\n  evidence: {result.evidence}")
    for correction in result.corrections:
        print(f"  correction ({correction.location}):\n    issue: {correction.issue}\n    corrected: {correction.corrected}\n"
              f"    [{'verified' if correction.verified else 'NOT verified'}: {correction.evidence}]")
    for figure in result.figures:
        print(f"  figure: {Path(args.out) / figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
