"""Algorithm 1 (CCPG, Section 5), as printed: the row "Algorithm 1 as printed (plain-gradient primal–dual, exact q and P)".

Claim: Algorithm 1 is a primal–dual method on Lagrangian (3) — with exact q and P, line 15's expected step is the
policy gradient of L (Theorem 2, Remark 2) and lines 17/19 descend L in η (λ = softplus(η)) — so its fixed points are
the Lagrangian's saddle points, which solve the C-CMDP (1). Section 5 states no convergence guarantee.

Checked: the gradient identities by central differences, strong duality of (3) over π(a | s, C_h), the
natural-gradient twin (the same fixed points) against the exact C-CMDP optimum, and the plain gradient over an
α × iterations sweep, whose slow convergence is reported as a finding; the errata (accumulators never reset, line 19's
η step, δ ∈ [0, 1)) are verified by runs with and without each fix. The row "CCPG as run in Section 6 (PPO)" reads
saved sampled runs: `python paper_checks/algorithm_1.py --section-6`.
Usage: python paper_checks/algorithm_1.py [--full] [--seed N] [--section-6]
"""

import sys

from clhf_exact.claims.algorithm_1 import CLAIM, SECTION_6
from clhf_exact.claims.script import main

if __name__ == "__main__":
    section_6 = "--section-6" in sys.argv
    if section_6:
        sys.argv.remove("--section-6")
    main(SECTION_6 if section_6 else CLAIM)
