"""Assumption 2.

Claim: Assumption 2: ℓ is L-Lipschitz and σ-strongly convex over [−H, H], ℓ(x) − (x − x')ℓ'(x') − σ(x − x')² ≥ ℓ(x'); satisfied by the logistic and squared losses.

Best constants on a dense grid against the closed forms; the inequality with σ, σ·1.05 and the usual modulus.
The verdict is the computation's.
Usage: python paper_checks/assumption_2.py [--full] [--seed N]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Assumption 2")
