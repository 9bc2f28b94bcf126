"""Storm, the field's exact model checker, as an independent check of the engine's numbers (needs ``stormpy``).

:func:`storm_values` model-checks PRISM text (from :func:`clhf_exact.io.export.to_prism`) in Storm's exact mode and
returns each formula's value at the initial state as a :class:`fractions.Fraction`. It sets what a user would
otherwise miss: Storm's multi-objective (PCAA) engine stops at an absolute precision of 1e-4 by default, even in
exact mode, so ``multi(...)`` queries are off by up to ~1e-4 unless the precision is set to 0, at which it refines
until the Pareto vertex is exact.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path


def storm_values(text: str, formulas: Sequence[str], folder: str | os.PathLike[str] | None = None) -> list[Fraction]:
    """Storm's exact value at the initial state of each of ``formulas`` on the PRISM program ``text``.

    Args:
        text: a PRISM program with one initial state (e.g. ``to_prism(mdp, costs, policy)``).
        formulas: PRISM property strings, e.g. ``'P=? [F "violated"]'``, ``'R{"r"}=? [C]'``,
            ``'multi(R{"r"}max=? [C], P<=1/10 [F "violated"])'``.
        folder: where the program file is written (default: a temporary folder, removed afterwards).

    Raises:
        ImportError: without ``stormpy`` (``pip install stormpy``; the test extra has it).
        ValueError: if the program has more than one initial state.
    """
    import stormpy

    if folder is None:
        with tempfile.TemporaryDirectory() as temporary:
            return storm_values(text, formulas, temporary)
    path = Path(folder) / "model.prism"
    path.write_text(text, encoding="utf-8")
    program = stormpy.parse_prism_program(str(path))
    properties = stormpy.parse_properties(";".join(formulas), program)
    model = stormpy.build_model[stormpy.Rational](program, properties)
    if len(model.initial_states) != 1:
        raise ValueError(f"text: expected a program with one initial state, got {len(model.initial_states)}")
    environment = stormpy.environments.exact()
    environment.modelchecker().multi().precision = stormpy.Rational(0)
    return [
        Fraction(
            str(
                stormpy.model_checking(model, prop, only_initial_states=True, environment=environment).get_value(
                    model.initial_states[0]
                )
            )
        )
        for prop in properties
    ]


__all__ = ["storm_values"]
