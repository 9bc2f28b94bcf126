"""Algorithm 1 (CCPG, Section 5).

Claim: the primal–dual method on Lagrangian (3) — λ = softplus(η), policy step (q − λP) ∇ ln π(a_h | s_h, C_h)
(Theorem 2, Remark 2), dual step (δ − P) ∇_η softplus(η) — solves the C-CMDP (1).

Checked as written (line 15's plain gradient, λ by line 17, exact q and P) on three binding instances against the
exact C-CMDP optimum, next to the natural-gradient exact twin, and with --full the sampled CCPG; the verdict is the
computation's (it can be refuted).
Usage: python paper_checks/algorithm_1.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Algorithm 1")
