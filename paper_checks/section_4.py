"""Section 4 (the decision function and its empirical risk minimisation), with Section 6.3's multi-constraint claim.

Claim: the decision function d_w(τ) = max_m Σ_h ĉ_{w,m}(s_h, a_h, s_{h+1}) fitted by minimising the empirical risk
(Equation 2) estimates the oracle I(2ρ(+1|τ) − 1 > 0) of Proposition 2 (sign(d*) = sign(2ρ − 1)), so that the
chance-constrained problem can be solved with the learned costs; with M heads it handles several constraints
(M = 2 recovers two constraints more accurately than M = 1).

Checked exactly: learned costs classify every valid trajectory of a small MDP, the C-CMDP solved with them is safe
under the true costs, and M = 1 vs M = 2 F1 on two true constraints.
Usage: python paper_checks/section_4.py [--full] [--seed N] [--out DIR]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 4")
