"""Proposition 3 (Appendix A): trajectory feedback cannot pin down an expected constraint.

Claim: there exist an MDP M and a cost function c_1 such that uncountably many ĉ_1 : S×A×S → [−1, 1] satisfy
Π_E(c_1; M) ⊊ Π_E(ĉ_1; M) although I(Σ_h ĉ_1(s_h, a_h, s_{h+1}) > 0) = ρ(+1|τ) for every valid trajectory τ
(Equation (4), clear trajectory feedback).

Checked on the paper's two-state MDP, symbolically for every p ∈ [0, 1) and with the exact engine on grids;
the verdict and the corrections are the computation's (clhf_exact.claims.proposition_3).
Usage: python paper_checks/proposition_3.py [--full] [--seed N] [--out DIR]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Proposition 3")
