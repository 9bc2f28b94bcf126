"""Figure 4 (learning stability).

Claim: Section 6.1, Figure 4: the proposed method has an advantage in learning stability over ICRL.

Decided from per-seed learning curves (exact return and true violation) by the reversal of their last half; the
shipped FrozenLake runs if present, else curves computed here at a small stated budget.
The verdict is the computation's.
Usage: python paper_checks/figure_4_stability.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Figure 4 (learning stability)")
