"""What a checked claim returns, and how checks are configured.

A check computes its claim from the definitions and decides the verdict from the numbers; nothing here
writes a verdict by hand. A claim that is not checked yet says so with the verdict ``not-checked``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

VERDICTS = ("confirmed", "confirmed-with-correction", "refuted", "inconclusive", "not-checked")


@dataclasses.dataclass(frozen=True)
class Correction:
    """An erratum: where the paper is wrong or incomplete, the corrected statement, and its check."""

    location: str
    issue: str
    corrected: str
    verified: bool
    evidence: str


@dataclasses.dataclass(frozen=True)
class ClaimResult:
    """The outcome of checking one claim of the paper.

    Attributes:
        claim: the claim's name as the paper numbers it, e.g. ``"Theorem 2"``.
        statement: the claim, stated.
        verdict: one of :data:`VERDICTS`.
        evidence: one line of evidence for the table.
        details: Markdown paragraphs for the report.
        numbers: every number the verdict rests on (JSON-serialisable).
        figures: figure files written, relative to the output folder.
        corrections: errata found while checking.
    """

    claim: str
    statement: str
    verdict: str
    evidence: str
    details: str = ""
    numbers: dict[str, Any] = dataclasses.field(default_factory=dict)
    figures: tuple[str, ...] = ()
    corrections: tuple[Correction, ...] = ()

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict: expected one of {VERDICTS}, got {self.verdict!r}")


@dataclasses.dataclass(frozen=True)
class CheckConfig:
    """How thoroughly to check, where to put figures, which seed.

    Attributes:
        full: the longer run (more random instances, finer grids).
        seed: seed of every ``numpy.random.Generator`` a check uses.
        out_dir: folder for figures; ``None`` to write none.
    """

    full: bool = False
    seed: int = 0
    out_dir: Path | None = None

    def figure_path(self, name: str) -> Path | None:
        if self.out_dir is None:
            return None
        folder = Path(self.out_dir) / "figures"
        folder.mkdir(parents=True, exist_ok=True)
        return folder / name
