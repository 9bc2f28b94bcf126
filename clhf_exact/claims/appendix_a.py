"""The proof step Propositions 3 and 4 share: the Appendix A MDP is one for every p ∈ [0, 1).

The construction is library code (:mod:`clhf_exact.counterexamples`); this module turns its symbolic decision into
the first :class:`~clhf_exact.claims.base.Check` of both claims.
"""

from __future__ import annotations

from clhf_exact.claims.base import Check
from clhf_exact.counterexamples import appendix_a_mdp_problems, symbolic_valid_triples, triple_name


def appendix_a_mdp_check() -> Check:
    """P(· | s, a) is a probability vector for every p ∈ [0, 1), and which triples are valid does not depend on p."""
    problems = appendix_a_mdp_problems()
    valid = ", ".join(triple_name(t) for t in symbolic_valid_triples())
    return Check("mdp", not problems,
                 "; ".join(problems) or f"rows are probability vectors for all p ∈ [0, 1); valid trajectories: {valid}")
