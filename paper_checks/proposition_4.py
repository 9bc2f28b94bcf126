"""Proposition 4 (Appendix A): policy feedback cannot pin down a chance constraint.

Claim: for any δ ∈ [0, ∞) there exist an MDP M and a cost function c_1 such that uncountably many
ĉ_1 : S×A×S → [−1, 1] satisfy Π_C(c_1, δ; M) ⊊ Π_C(ĉ_1, δ; M) although I(v_{ĉ_1}^π(P_1) > 0) = ρ'(+1|π) for
every policy π (Equation (5), clear policy feedback).

Checked on the paper's two-state MDP with δ = p, symbolically for every p ∈ [0, 1) and with the exact engine
on grids; the paper's omitted ĉ_1 is supplied (ĉ_1 ≡ −t) and the δ for which the claim holds are decided.
The verdict and the corrections are the computation's (clhf_exact.claims.proposition_4).
Usage: python paper_checks/proposition_4.py [--full] [--seed N] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    from clhf_exact.claims import proposition_4
    from clhf_exact.claims.base import CheckConfig

    parser = argparse.ArgumentParser(description="Check Proposition 4 of the paper.")
    parser.add_argument("--full", action="store_true", help="finer grids of p, ĉ_1 and x, more random instances")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="folder for figures (written to OUT/figures/)")
    args = parser.parse_args(argv)
    result = proposition_4.run(CheckConfig(full=args.full, seed=args.seed, out_dir=Path(args.out) if args.out else None))
    print(f"{result.claim}: {result.verdict}\n  claim: {result.statement}\n  evidence: {result.evidence}")
    for correction in result.corrections:
        print(f"  correction ({correction.location}):\n    issue: {correction.issue}\n    corrected: {correction.corrected}\n"
              f"    [{'verified' if correction.verified else 'NOT verified'}: {correction.evidence}]")
    for figure in result.figures:
        print(f"  figure: {Path(args.out) / figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
