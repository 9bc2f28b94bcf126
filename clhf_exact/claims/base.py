"""The claim pattern: what a checked claim returns, how checks are configured, and how the registry names them.

A check computes its claim from the definitions and decides the verdict from the numbers; nothing here
writes a verdict by hand. A claim that is not checked yet says so with the verdict ``not-checked``.

Every claim module follows one pattern (:class:`ClaimModule`): ``CLAIM`` (the claim's name as the paper numbers
it), ``STATEMENT``, the computations (``check_*`` functions returning the numbers), a verdict rule (``decide``
on the numbers, or :func:`verdict_from` on proof steps written as :class:`Check`) and ``run(config)`` (a
:class:`ClaimCheck`) returning a :class:`ClaimResult`. The registry (:data:`clhf_exact.claims.report.CLAIMS`)
lists :class:`RegisteredClaim` rows and is checked when it is imported (:func:`check_registry`), so a misspelt
module or function fails on import, not in the middle of `clhf-exact check`.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, NamedTuple, Protocol, runtime_checkable

from clhf_exact.figures import FigureOptions, check_figure_options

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
    """How thoroughly to check, where to put figures and how to write them, which seed.

    Attributes:
        full: the longer run (more random instances, finer grids).
        seed: seed of every ``numpy.random.Generator`` a check uses.
        out_dir: folder for figures; ``None`` to write none.
        figures: format, dpi and width of the figures (PNG by default, which the report embeds).
        results: folders of saved experiment results the experiment rows read (``--results DIR``); ``None``: the
            experiment commands' default output folders under the working directory (the rows say so).
        shipped_evidence: whether the experiment rows also read the package's shipped evidence
            (:mod:`clhf_exact.claims.evidence`).
    """

    full: bool = False
    seed: int = 0
    out_dir: Path | None = None
    figures: FigureOptions = dataclasses.field(default_factory=FigureOptions)
    results: tuple[Path, ...] | None = None
    shipped_evidence: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "figures", check_figure_options(self.figures))
        if self.results is not None:
            if isinstance(self.results, (str, Path)) or not all(isinstance(f, (str, Path)) for f in self.results):
                raise ValueError(f"results: expected None or a sequence of folder paths, got {self.results!r}")
            object.__setattr__(self, "results", tuple(Path(folder) for folder in self.results))
        if not isinstance(self.shipped_evidence, bool):
            raise ValueError(f"shipped_evidence: expected a bool, got {self.shipped_evidence!r}")

    def figure_path(self, name: str) -> Path | None:
        """``out_dir/figures/name`` with the suffix of :attr:`figures`' format (the folder created), or ``None``."""
        if self.out_dir is None:
            return None
        folder = Path(self.out_dir) / "figures"
        folder.mkdir(parents=True, exist_ok=True)
        return self.figures.path(folder / name)


@dataclasses.dataclass(frozen=True)
class Check:
    """One statement of a proof, verified: its name, whether it holds, what was computed."""

    name: str
    passed: bool
    detail: str


def verdict_from(checks: Sequence[Check], corrections: Sequence[Correction], explained: dict[str, str]) -> str:
    """The verdict the checks decide.

    A failed check that no verified correction explains (``explained`` maps a check's name to the
    correction's location) refutes the claim with its construction; failures that verified corrections
    explain give "confirmed-with-correction"; no failure gives "confirmed".
    """
    verified = {c.location for c in corrections if c.verified}
    unexplained = [c for c in checks if not c.passed and explained.get(c.name) not in verified]
    if unexplained or any(not c.verified for c in corrections):
        return "refuted"
    return "confirmed-with-correction" if corrections else "confirmed"


class ClaimCheck(Protocol):
    """The check of one claim: ``config`` → :class:`ClaimResult`, its verdict decided from the numbers it computed.

    Further parameters (a perturbed construction, an alternative procedure) must have defaults: the registry calls
    the check with the config alone.
    """

    def __call__(self, config: CheckConfig, /) -> ClaimResult: ...


@runtime_checkable
class ClaimModule(Protocol):
    """A module that checks one claim of the paper.

    Attributes:
        CLAIM: the claim's name as the paper numbers it, the registry's row name.
        STATEMENT: the claim, stated (the report's "Claim." paragraph).
        run: its :class:`ClaimCheck`.
    """

    CLAIM: str
    STATEMENT: str

    def run(self, config: CheckConfig) -> ClaimResult: ...


#: Where every check lives; a registry target outside it is a reason for not checking, written as prose.
CLAIMS_PACKAGE = "clhf_exact.claims."


class RegisteredClaim(NamedTuple):
    """One row of the claim registry.

    Attributes:
        claim: the claim's name as the paper numbers it, e.g. ``"Theorem 2"``.
        statement: the claim in one line, for rows that could not be computed.
        target: the check, ``"clhf_exact.claims.module"`` (its ``run``) or ``"clhf_exact.claims.module:function"``;
            or, for a claim without a check, the reason (prose), reported as ``not-checked``.
    """

    claim: str
    statement: str
    target: str

    @property
    def checked(self) -> bool:
        return self.target.startswith(CLAIMS_PACKAGE)

    def check(self) -> ClaimCheck:
        """The registered check (imports its module)."""
        module, _, function = self.target.partition(":")
        return getattr(importlib.import_module(module), function or "run")


def check_registry(rows: Iterable[tuple[str, str, str]]) -> tuple[RegisteredClaim, ...]:
    """The rows as :class:`RegisteredClaim`, each checked: a name and a statement, no name twice, and every target a
    :class:`ClaimCheck` — its module imports, the function exists, accepts the config alone and is annotated to
    return a :class:`ClaimResult` — a module target being a :class:`ClaimModule` whose ``CLAIM`` is the row's name.

    Raises:
        ValueError: naming the row and what is wrong with it.
    """
    registry, seen = [], set()
    for index, row in enumerate(rows):
        if not (isinstance(row, tuple) and len(row) == 3 and all(isinstance(field, str) and field for field in row)):
            raise ValueError(
                f"CLAIMS[{index}]: expected (claim, statement, target), three non-empty strings, got {row!r}"
            )
        entry = RegisteredClaim(*row)
        if entry.claim in seen:
            raise ValueError(f"CLAIMS[{index}]: expected each claim once, got {entry.claim!r} twice")
        seen.add(entry.claim)
        if entry.checked:
            _check_target(f"CLAIMS[{index}] ({entry.claim})", entry)
        elif not any(character.isspace() for character in entry.target):
            raise ValueError(
                f"CLAIMS[{index}] ({entry.claim}): expected a target in {CLAIMS_PACKAGE}* or a reason for "
                f"not checking (prose), got {entry.target!r}"
            )
        registry.append(entry)
    return tuple(registry)


def _check_target(where: str, entry: RegisteredClaim) -> None:
    module_name, _, function = entry.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        if error.name != module_name and not module_name.startswith(f"{error.name}."):
            raise  # the module exists; something it imports does not
        raise ValueError(
            f"{where}: expected an importable module, got {module_name!r} (no module {error.name!r})"
        ) from None
    if not function:
        if not isinstance(module, ClaimModule):
            missing = [name for name in ("CLAIM", "STATEMENT", "run") if not hasattr(module, name)]
            raise ValueError(f"{where}: expected {module_name} to define CLAIM, STATEMENT and run, it lacks {missing}")
        if module.CLAIM != entry.claim:
            raise ValueError(f"{where}: expected {module_name}.CLAIM == {entry.claim!r}, got {module.CLAIM!r}")
    check = getattr(module, function or "run", None)
    if not callable(check):
        raise ValueError(f"{where}: expected a function {function or 'run'!r} in {module_name}, got {check!r}")
    signature = inspect.signature(check)
    try:
        signature.bind(CheckConfig())
    except TypeError:
        raise ValueError(
            f"{where}: expected {entry.target} to take the config alone, got the signature {signature}"
        ) from None
    if signature.return_annotation not in (ClaimResult, "ClaimResult"):
        raise ValueError(
            f"{where}: expected {entry.target} to return a ClaimResult, got the annotation "
            f"{signature.return_annotation!r}"
        )
