"""Proposition 2 (Section 3).

Claim: given an oracle τ ↦ I(2ρ(+1|τ) − 1 > 0) (resp. π ↦ I(2ρ'(+1|π) − 1 > 0)), under Assumption 1 one can
determine whether a policy π is safe in the C-CMDP (resp. E-CMDP) given P_1, P and r, since
P^π(ν(T) > 0) = Σ_{τ∈𝒯} P_1(s_1) Π_h P(s_{h+1}|s_h, a_h) π_h(a_h|s_h) I(2ρ(+1|τ) − 1 > 0).

Checked exactly on random MDPs with several feedback models, Assumption 1 decided exactly for each; the verdict
and the corrections are the computation's.
Usage: python paper_checks/proposition_2.py [--full] [--seed N] [--out DIR]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Proposition 2")
