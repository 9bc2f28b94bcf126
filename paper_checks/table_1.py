"""Table 1 (Section 3): which feedback serves which constraint.

Claim: trajectory feedback can be used for chance constraints but not for expected constraints; policy feedback
for expected constraints but not for chance constraints.

Each cell is computed from the checks of Propositions 1–4: a construction and found counterexamples for the
IMPOSSIBLE cells, the verified oracle procedure for the POSSIBLE cells. The verdict is the computation's.
Usage: python paper_checks/table_1.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Table 1")
