"""The proof step Propositions 3 and 4 share: the Appendix A MDP is one for every p ∈ [0, 1).

The construction is library code (:mod:`clhf_exact.theory.counterexamples`); this module turns its symbolic decision into
the first :class:`~clhf_exact.claims.base.Check` of both claims, and words the sets of p where a step fails
(:func:`fails_for`).
"""

from __future__ import annotations

import sympy as sp

from clhf_exact.claims.base import Check
from clhf_exact.theory.counterexamples import (
    P_DOMAIN,
    appendix_a_mdp_problems,
    format_set,
    symbolic_valid_triples,
    triple_name,
)


def fails_for(values: sp.Set) -> str:
    """Where a proof step fails, in words: ``"fails for p ∈ [0, 1/5)"``, or ``"holds for every p ∈ [0, 1)"`` when
    ``values`` is empty (not "fails for p ∈ ∅")."""
    if values.is_empty is True:
        return f"holds for every p ∈ {format_set(P_DOMAIN)}"
    return f"fails for p ∈ {format_set(values)}"


def appendix_a_mdp_check() -> Check:
    """P(· | s, a) is a probability vector for every p ∈ [0, 1), and which triples are valid does not depend on p."""
    problems = appendix_a_mdp_problems()
    valid = ", ".join(triple_name(t) for t in symbolic_valid_triples())
    return Check(
        "mdp",
        not problems,
        "; ".join(problems) or f"rows are probability vectors for all p ∈ [0, 1); valid trajectories: {valid}",
    )
