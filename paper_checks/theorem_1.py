"""Theorem 1 (Section 4.2; proof in Appendix B).

Claim: for any δ ∈ (0, 1) and α > 0, with probability at least 1 − δ, simultaneously for every d ∈ ℋ and every K,
R_D(d*) − R_D(d) ≤ αL + (L²/(σK)) log(𝒩_α/δ) − (σ/2) L_{2,K}(d, d*); for the tabular class, with
𝒩_α = (2H/α)^{|S×A×S|} and α optimised, L_{2,K}(d̂*, d*) ≤ (2L²|S×A×S|/(σ²K)) log(2σHL/(δL|S×A×S|)).

Checked by repeated i.i.d. and sequential datasets with the exact ERM on every prefix (failure frequency with a
Clopper–Pearson interval), with the special case's constants, covering number and log term corrected.
Usage: python paper_checks/theorem_1.py [--full] [--seed N] [--out DIR]
"""

from clhf_exact.claims.script import main

if __name__ == "__main__":
    main("Theorem 1")
