"""Proposition 1 (informal; Section 3), on random small MDPs.

Claim: cost functions learned through trajectory (resp. policy) feedback may induce an E-CMDP (resp. C-CMDP)
whose safe policy is not safe in the true E-CMDP (resp. C-CMDP) induced by the true cost functions.

The finders of clhf_exact.theory.counterexample_search search for such learned costs (an LP for trajectory feedback,
a zero-mean shaping family for policy feedback), verify each one exactly, and must stay silent on instances
where no counterexample can exist. The verdict is the computation's.
Usage: python paper_checks/proposition_1.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Proposition 1")
