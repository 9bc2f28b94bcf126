"""Section 6.1: the modified FrozenLake experiment as specified.

Claim (implicit in the experiment): with danger cost 0.2, cost −0.3 elsewhere, H = 50 and δ = 0.1 the chance
constraint shapes the optimal policy, and the proposed method "achieves a return of more than 30".

Checked with exact optima (unconstrained backward induction vs the exact C-CMDP optimum), and a grid search for
the smallest change of the safe-step cost that makes the constraint bind. The verdict is the computation's.
Usage: python paper_checks/section_6_1.py
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 6.1")
