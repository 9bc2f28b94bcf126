"""Section 6.1: the modified FrozenLake experiment as specified — the constraint row (the robust erratum).

Claim (implicit in the experiment): with danger cost 0.2, cost −0.3 elsewhere, H = 50 and δ = 0.1 the chance
constraint shapes the optimal policy, and demonstrations labelled by it support Figure 3's constraint recovery.

Checked with exact optima over every goal cell, reward reading and start (a violation needs more than 30 danger
steps), the demonstrators' exact violation probabilities, and a grid search for the smallest change of the
safe-step cost that makes the constraint bind. The return claim is `section_6_1_return.py`. The verdict is the
computation's.
Usage: python paper_checks/section_6_1.py
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Section 6.1 (constraint)")
