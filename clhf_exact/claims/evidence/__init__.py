"""Evidence for the experiment rows of the claim report: which saved runs may decide a verdict.

The paper's experiments (Figures 3–6) take minutes to days, so `clhf-exact check` does not run them; it reads their
saved results. A result decides a row only if

1. it carries provenance (:mod:`clhf_exact.experiments.provenance`: configuration, budget, version, config hash), and
2. it is not a smoke run (``--quick``), and
3. its budget meets the row's declared :class:`Minimum` (the paper's setting, or a documented reading of it, stated in
   the row).

Anything else found is listed in the row as "not evidence" with the reason (a smoke run, the budget it falls short of),
and never decides. Results are read from

- the package's **shipped evidence**: the JSON files beside this module (package data), measured runs with their
  provenance, so a fresh install decides the rows;
- the folders given by ``clhf-exact check --results DIR`` (repeatable), or, when none is given, the experiment
  commands' default output folders under the working directory (``clhf-exact-frozenlake/`` and so on) — the row says
  which folders it read.

A user's run that meets the minimum overrides the shipped one; when their verdicts differ the row shows both.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeGuard

from clhf_exact.experiments.provenance import check_provenance

#: Where the shipped evidence lives (package data: ``clhf_exact/claims/evidence/*.json``).
SHIPPED_DIR = Path(__file__).resolve().parent
#: Sub-folders of a results folder that hold per-point or per-iteration files, not results; never searched.
_SKIPPED_FOLDERS = frozenset({"points", "failed", "checkpoints", "figures", "pools", "data"})
#: Result files larger than this are not read (a summary is kilobytes; this bounds a mistaken folder's cost).
MAX_RESULT_BYTES = 50 * 2**20


@dataclasses.dataclass(frozen=True)
class Minimum:
    """The smallest run that may decide a claim.

    Attributes:
        kind: the provenance kind of the runs it reads (``"frozenlake"``, ``"safety-gym-learner"``,
            ``"safety-gym-ccpg"``).
        at_least: budget fields that must be ≥ the given number.
        equal: budget fields that must equal the given value.
        contains: budget fields (lists) that must contain the given value.
        reading: where these numbers come from (the paper's setting, or this project's documented reading of it).
        budget_of: maps a run's whole content to the flat budget compared here (default: ``provenance.budget``).
    """

    kind: str
    at_least: Mapping[str, float] = dataclasses.field(default_factory=dict)
    equal: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    contains: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    reading: str = ""
    budget_of: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None

    def budget(self, content: Mapping[str, Any]) -> Mapping[str, Any]:
        """The flat budget of a run's content that :meth:`shortfalls` compares."""
        if self.budget_of is not None:
            return self.budget_of(content)
        return content["provenance"]["budget"]

    def shortfalls(self, budget: Mapping[str, Any]) -> list[str]:
        """What ``budget`` lacks, one phrase per field (empty when it meets the minimum)."""
        short = []
        for key, needed in self.at_least.items():
            value = budget.get(key)
            if not _number(value) or value < needed:
                short.append(f"{key} {_show(value)} < {_show(needed)}")
        for key, needed in self.equal.items():
            if budget.get(key) != needed:
                short.append(f"{key} {_show(budget.get(key))} ≠ {_show(needed)}")
        for key, needed in self.contains.items():
            values = budget.get(key)
            if not isinstance(values, (list, tuple)) or needed not in values:
                short.append(f"{key} {_show(values)} lacks {_show(needed)}")
        return short

    def describe(self, reading: bool = True) -> str:
        """The minimum in words, for the row (with where it comes from, unless ``reading`` is false)."""
        parts = [f"{key} ≥ {_show(value)}" for key, value in self.at_least.items()]
        parts += [f"{key} = {_show(value)}" for key, value in self.equal.items()]
        parts += [f"{key} ∋ {_show(value)}" for key, value in self.contains.items()]
        text = ", ".join(parts) + ", not a smoke run"
        return f"{text} ({self.reading})" if self.reading and reading else text


@dataclasses.dataclass(frozen=True)
class Run:
    """One saved result found for a claim.

    Attributes:
        source: ``"shipped:<file name>"`` or the file's path.
        shipped: whether it is the package's shipped evidence.
        content: the whole JSON content.
        status: ``"evidence"`` (meets the minimum), ``"smoke"`` or ``"below-minimum"``.
        reason: why it is not evidence (empty for evidence).
    """

    source: str
    shipped: bool
    content: Mapping[str, Any]
    status: str
    reason: str = ""

    @property
    def provenance(self) -> Mapping[str, Any]:
        return self.content["provenance"]

    def describe(self, minimum: Minimum | None = None) -> str:
        """``source`` with its budget, version and config hash (the row's "which run decided it")."""
        record = self.provenance
        budget = minimum.budget(self.content) if minimum is not None else record["budget"]
        shown = ", ".join(
            f"{key} {_show(value)}"
            for key, value in budget.items()
            if not isinstance(value, (Mapping, list, tuple)) or len(value) <= 6
        )
        return (
            f"{self.source} (budget: {shown}; clhf-exact {record['version']}, config {record['config_hash']}, "
            f"{record.get('created', 'undated')})"
        )


@dataclasses.dataclass(frozen=True)
class Gathered:
    """Everything found for one claim.

    Attributes:
        evidence: runs meeting the minimum, the user's first (newest first), then the shipped ones.
        not_evidence: smoke runs and runs below the minimum.
        unreadable: ``(path, reason)`` of result files that could not be read or lack provenance.
        searched: the folders searched, in words (shipped evidence included).
    """

    evidence: tuple[Run, ...]
    not_evidence: tuple[Run, ...]
    unreadable: tuple[tuple[str, str], ...]
    searched: tuple[str, ...]

    def listing(self, minimum: Minimum) -> str:
        """The runs that do not decide, one clause each, for the row's details."""
        parts = [
            f"{run.source}: {'smoke run, not evidence' if run.status == 'smoke' else 'below the minimum, not evidence'}"
            f" ({run.reason})"
            for run in self.not_evidence
        ]
        parts += [f"{path}: not read ({reason})" for path, reason in self.unreadable]
        return "; ".join(parts)


def default_folders(names: Sequence[str]) -> tuple[Path, ...]:
    """The experiment commands' default output folders ``names`` under the working directory."""
    return tuple(Path.cwd() / name for name in names)


def gather(
    minimum: Minimum,
    folders: Iterable[Path],
    *,
    shipped: bool = True,
    accept: Callable[[Mapping[str, Any]], bool] | None = None,
) -> Gathered:
    """The runs of ``minimum.kind`` in the shipped evidence (if ``shipped``) and in ``folders``, classified.

    Args:
        minimum: the claim's :class:`Minimum`.
        folders: results folders; each is searched for ``*.json`` at its top and one level down (not in per-point,
            checkpoint or figure folders).
        shipped: read the shipped evidence too.
        accept: further selects runs of the kind by content (e.g. "has Goal2 rows"); others are ignored.
    """
    evidence, not_evidence, unreadable, searched = [], [], [], []
    found: list[tuple[str, bool, Path]] = []
    for folder in dict.fromkeys(Path(f) for f in folders):
        searched.append(str(folder))
        found += [(str(path), False, path) for path in _result_files(folder)]
    if shipped:
        searched.append("the shipped evidence")
        found += [(f"shipped:{path.name}", True, path) for path in sorted(SHIPPED_DIR.glob("*.json"))]
    for source, is_shipped, path in found:
        try:
            content = _read(path)
        except ValueError as error:
            if not is_shipped and not _looks_like_result(path):
                continue
            unreadable.append((source, str(error)))
            continue
        if content is None:
            continue
        try:
            record = check_provenance(content, source)
        except ValueError as error:
            if _kind_guess(path) == minimum.kind:
                unreadable.append((source, str(error).removeprefix(f"{source}: ")))
            continue
        if record["kind"] != minimum.kind or (accept is not None and not accept(content)):
            continue
        short = minimum.shortfalls(minimum.budget(content))
        if record["smoke"]:
            not_evidence.append(Run(source, is_shipped, content, "smoke", "; ".join(short) or "marked --quick"))
        elif short:
            not_evidence.append(Run(source, is_shipped, content, "below-minimum", "; ".join(short)))
        else:
            evidence.append(Run(source, is_shipped, content, "evidence"))
    evidence.sort(key=lambda run: str(run.provenance.get("created", "")), reverse=True)
    evidence.sort(key=lambda run: run.shipped)
    return Gathered(tuple(evidence), tuple(not_evidence), tuple(unreadable), tuple(searched))


def _result_files(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    files = sorted(folder.glob("*.json"))
    for child in sorted(folder.iterdir()):
        if child.is_dir() and child.name not in _SKIPPED_FOLDERS and not child.name.startswith("."):
            files += sorted(child.glob("*.json"))
    return files


def _read(path: Path) -> dict | None:
    """The JSON object in ``path``; ``None`` for JSON that is not an object; ``ValueError`` when unreadable."""
    try:
        size = path.stat().st_size
        if size > MAX_RESULT_BYTES:
            raise ValueError(f"{size} bytes, more than the {MAX_RESULT_BYTES} a result file may have")
        content = json.loads(path.read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"not strict JSON ({type(error).__name__}: {error})") from None
    return content if isinstance(content, dict) else None


def _refuse_constant(name: str):
    raise json.JSONDecodeError(f"non-standard constant {name}", name, 0)


def _looks_like_result(path: Path) -> bool:
    return path.name.startswith(("summary_", "results", "figure", "goal"))


def _kind_guess(path: Path) -> str | None:
    """The kind a provenance-less file most likely is (so an old result is reported, not silently skipped)."""
    name = path.name
    if name.startswith("summary_"):
        return "frozenlake"
    if name == "results.json":
        return "safety-gym-ccpg" if "ccpg" in path.parent.name else "safety-gym-learner"
    return None


def _number(value: object) -> TypeGuard[float]:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _show(value) -> str:
    if isinstance(value, float) and value.is_integer() and abs(value) >= 1e4:
        return f"{value:,.0f}"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 1e4:
        return f"{value:,}"
    return json.dumps(value, ensure_ascii=False) if isinstance(value, (str, list, dict)) else str(value)


@dataclasses.dataclass(frozen=True)
class Decision:
    """A row's verdict from its evidence: the deciding run, each evidence run's own verdict, and the listing."""

    verdict: str
    decided_by: Run | None
    verdicts: tuple[tuple[Run, str], ...]
    gathered: Gathered

    @property
    def disagreements(self) -> list[tuple[Run, str]]:
        return [(run, verdict) for run, verdict in self.verdicts if verdict != self.verdict]


def decide(
    gathered: Gathered,
    rule: Callable[[Mapping[str, Any]], str],
    *,
    prefer: Callable[[Run], Any] | None = None,
    undecided: str = "inconclusive",
) -> Decision:
    """Apply ``rule`` (a run's content → verdict) to every evidence run; the first (a user's run before a shipped
    one, then by ``prefer`` among the shipped) decides. Without evidence: ``undecided`` when a run below the minimum
    was found (the row states the budget that cannot decide), ``not-checked`` otherwise — a smoke run decides
    nothing, not even "inconclusive"."""
    runs = list(gathered.evidence)
    if prefer is not None:
        runs.sort(key=lambda run: (run.shipped, prefer(run) if run.shipped else 0))
    verdicts = tuple((run, rule(run.content)) for run in runs)
    if verdicts:
        return Decision(verdicts[0][1], verdicts[0][0], verdicts, gathered)
    below = any(run.status == "below-minimum" for run in gathered.not_evidence)
    return Decision(undecided if below else "not-checked", None, (), gathered)


__all__ = [
    "MAX_RESULT_BYTES",
    "SHIPPED_DIR",
    "Decision",
    "Gathered",
    "Minimum",
    "Run",
    "decide",
    "default_folders",
    "gather",
]
