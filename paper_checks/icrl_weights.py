"""Section 6.2 (ICRL importance weights).

Claim: Section 6.2: ICRL's importance weight ω(τ) = Π_h ω(s_h, a_h) diverged with the long horizon H = 200.

Computed exactly on the package's lakes: E[ω²] of the demonstrator-to-learner likelihood ratio by a forward pass,
the range of log ω by max-/min-plus passes, and the effective sample size of ⌊23000/H⌋ rollouts; from which H the
weights are unusable.
The verdict is the computation's.
Usage: python paper_checks/icrl_weights.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 6.2 (ICRL importance weights)")
