"""Proposition 4 (Appendix A): policy feedback cannot pin down a chance constraint.

Claim: for any δ ∈ [0, ∞) there exist an MDP M and a cost function c_1 such that uncountably many
ĉ_1 : S×A×S → [−1, 1] satisfy Π_C(c_1, δ; M) ⊊ Π_C(ĉ_1, δ; M) although I(v_{ĉ_1}^π(P_1) > 0) = ρ'(+1|π) for
every policy π (Equation (5), clear policy feedback).

Checked on the paper's two-state MDP with δ = p, symbolically for every p ∈ [0, 1) and with the exact engine
on grids; the paper's omitted ĉ_1 is supplied (ĉ_1 ≡ −t) and the δ for which the claim holds are decided.
The verdict and the corrections are the computation's (clhf_exact.claims.proposition_4).
Usage: python paper_checks/proposition_4.py [--full] [--seed N] [--out DIR]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Proposition 4")
