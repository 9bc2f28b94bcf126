"""Type aliases of the public API's arguments, for annotations: every function still checks its input at run time
and raises a ``ValueError`` naming the argument.

``CostsLike`` and ``ThresholdsLike`` live in :mod:`clhf_exact.costs` and ``MemoryBudget`` in :mod:`clhf_exact.budget`
(the layers below); they are re-exported here so that one import gives all of them.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy.typing as npt

from clhf_exact.budget import MemoryBudget
from clhf_exact.costs import CostsLike, ThresholdsLike
from clhf_exact.engine.lattice_policy import LatticePolicy
from clhf_exact.policy import AugmentedPolicy, MarkovPolicy, SoftmaxPolicy

#: A policy as the exact functions take it (:func:`clhf_exact.policy.as_policy`): a Markov policy π ``(H, S, A)``
#: (an object, a softmax policy or the array of probabilities), or a cost-augmented policy π_h(a | s, C_h) on the
#: layered MDP or on the cost lattice.
PolicyLike: TypeAlias = "MarkovPolicy | SoftmaxPolicy | AugmentedPolicy | LatticePolicy | npt.ArrayLike"

__all__ = ["CostsLike", "MemoryBudget", "PolicyLike", "ThresholdsLike"]
