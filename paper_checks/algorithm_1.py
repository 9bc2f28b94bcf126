"""Algorithm 1 (CCPG, Section 5).

Claim: the primal–dual method on Lagrangian (3) — λ = softplus(η), policy step (q − λP) ∇ ln π(a_h | s_h, C_h)
(Theorem 2, Remark 2), dual step (δ − P) ∇_η softplus(η) — solves the C-CMDP (1).

Checked with the exact twin (exact Q_h, P_h and violation probability) on the binding FrozenLake at δ = 0.1
against the exact C-CMDP optimum; the verdict is the computation's.
Usage: python paper_checks/algorithm_1.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Algorithm 1")
