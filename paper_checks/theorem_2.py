"""Theorem 2 (Section 5; proof in Appendix C), with Remark 2.

Claim: ∇_v P^{π_v}(max_n C_{n,H+1} > 0) = Σ_h E^{π_v}[P_h(S_h, A_h, C_h) ∇_v ln π_{v,h}(A_h | S_h)], where
P_h(s, a, c) = P(max_n C_{n,H+1} > 0 | S_h = s, A_h = a, C_h = c); it still holds with P_h − V_h in place of P_h
and for policies that depend on C_h (Remark 2).

Checked on random MDPs against torch autograd and finite differences; the verdict is the computation's.
Usage: python paper_checks/theorem_2.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Theorem 2")
