"""Section 3 (oracle suffices for a near-optimal policy).

Claim: Section 3: the oracle τ ↦ I(2ρ(+1|τ) − 1 > 0) suffices to find a near-optimal policy, given P_1, P and r.

The C-CMDP solved from oracle answers alone (history MDP, one call per valid trajectory) and from one call per
terminal class (s, C_{H+1}), against the true optimum; a wrong oracle must refute.
The verdict is the computation's.
Usage: python paper_checks/section_3_oracle.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 3 (oracle suffices for a near-optimal policy)")
