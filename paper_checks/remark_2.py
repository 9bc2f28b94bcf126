"""Remark 2 (V_h's domain).

Claim: Remark 2: V_h(s, c) := Σ_a π(a|s) P_h(s, a, c) for (s, c) ∈ S × ℝ.

With N = 2 costs V_h depends on both coordinates of C_h (a witness at equal C_1); the full-vector and a C_1-only
baseline both keep the gradient unbiased (against autograd).
The verdict is the computation's.
Usage: python paper_checks/remark_2.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Remark 2 (V_h's domain)")
