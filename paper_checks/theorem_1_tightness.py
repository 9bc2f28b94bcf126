"""Theorem 1 (M > 1 and the printed class).

Claim: Theorem 1 with M heads (covering exponent) and the printed class ĉ ∈ [−H, H]^M (interval B).

Cover and local rank for M = 1, 2; the printed class's bound on one trajectory by exact Binomial sums; the corrected
bound's slack ratio on worst-case instances (which multiplicative errors an experiment can catch).
The verdict is the computation's.
Usage: python paper_checks/theorem_1_tightness.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Theorem 1 (M > 1 and the printed class)")
