"""Lagrangian (3): strong duality over Markov policies.

Claim: Section 5: it is unclear if strong duality holds for Lagrangian (3).

Markov dual by enumerating deterministic Markov policies (exact breakpoints in λ), Markov primal bounded by branch and
bound, augmented optimum over π(a | s, C_h): a certified gap, or none over the instances tried.
The verdict is the computation's.
Usage: python paper_checks/markov_duality.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Lagrangian (3): strong duality over Markov policies")
