"""Provenance of saved experiment results: what was run, at what budget, by which version.

Every result file an experiment command writes (``summary_<optimizer>.json`` of ``clhf-exact frozenlake``,
``results.json`` of ``clhf-exact safety-gym run`` and ``safety-gym ccpg``) carries a top-level ``"provenance"``
object made by :func:`provenance`:

- ``kind``: which experiment (``"frozenlake"``, ``"safety-gym-learner"``, ``"safety-gym-ccpg"``, or a
  ``"benchmark"``);
- ``config``: every setting of the run (strict JSON);
- ``config_hash``: the first 16 hex digits of the SHA-256 of ``config`` written canonically (sorted keys, no
  spaces), so two files of one configuration can be recognised without comparing every field;
- ``budget``: the numbers a claim's minimum is compared with (seeds, steps, iterations, horizon, ...);
- ``smoke``: ``True`` for ``--quick`` runs, which never decide a verdict whatever their budget;
- ``version``: the package version that wrote it; ``created``: UTC time, ISO 8601; ``command``: the command line;
- ``commit``: the git commit of the package's source when it runs from a git checkout (an editable install), with
  ``+dirty`` if the tree has uncommitted changes; ``None`` otherwise (files written before it existed lack the field).

The claim report (:mod:`clhf_exact.claims.evidence`) decides an experiment row only from files whose budget meets the
row's declared minimum and that are not smoke runs.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from clhf_exact.experiments.reporting import json_safe

KINDS = ("frozenlake", "safety-gym-learner", "safety-gym-ccpg", "benchmark")


def config_hash(config: Mapping[str, Any]) -> str:
    """The first 16 hex digits of the SHA-256 of ``config`` as canonical strict JSON (sorted keys, no spaces)."""
    text = json.dumps(json_safe(dict(config)), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def provenance(
    kind: str, config: Mapping[str, Any], budget: Mapping[str, Any], *, smoke: bool, command: str | None = None
) -> dict[str, Any]:
    """The ``"provenance"`` object of a saved result (the module docstring lists its fields).

    Args:
        kind: one of :data:`KINDS`.
        config: every setting of the run.
        budget: the numbers a claim's minimum reads (e.g. ``{"seeds": 5, "horizon": 50, "max_steps": 50000}``).
        smoke: whether this is a smoke run (``--quick``).
        command: the command line; default ``sys.argv`` joined.
    """
    from clhf_exact._version import __version__

    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    if not isinstance(smoke, bool):
        raise ValueError(f"smoke: expected a bool, got {smoke!r}")
    config = json_safe(dict(config))
    return {
        "kind": kind,
        "config": config,
        "config_hash": config_hash(config),
        "budget": json_safe(dict(budget)),
        "smoke": smoke,
        "version": __version__,
        "created": datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat(),
        "command": command
        if command is not None
        else " ".join(["clhf-exact" if i == 0 else a for i, a in enumerate(sys.argv)]),
        "commit": source_commit(),
    }


def source_commit() -> str | None:
    """The git commit of the checkout the package is imported from (``+dirty`` with uncommitted changes to tracked
    files), or ``None`` when it is not in one or git is not installed."""
    source = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(source), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    if git("rev-parse", "--show-toplevel") != str(source):
        return None  # an installed copy inside some other repository is not this package's checkout
    commit = git("rev-parse", "HEAD")
    if commit is None:
        return None
    return commit + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def check_provenance(content: Any, where: str) -> dict[str, Any]:
    """The ``"provenance"`` object of a loaded result file ``content``, checked; ``ValueError`` naming ``where``
    (the file) and the field when it is missing or malformed (a file written before provenance existed included)."""
    if not isinstance(content, Mapping) or not isinstance(content.get("provenance"), Mapping):
        raise ValueError(
            f"{where}: expected a result file with a 'provenance' object (written by clhf-exact ≥ 0.2); "
            "rerun the experiment to record its configuration and budget"
        )
    record = content["provenance"]
    for field, kind in (
        ("kind", str),
        ("config", Mapping),
        ("config_hash", str),
        ("budget", Mapping),
        ("smoke", bool),
        ("version", str),
    ):
        if not isinstance(record.get(field), kind):
            raise ValueError(f"{where}: provenance.{field}: expected a {kind.__name__}, got {record.get(field)!r}")
    if record["kind"] not in KINDS:
        raise ValueError(f"{where}: provenance.kind: expected one of {KINDS}, got {record['kind']!r}")
    if config_hash(record["config"]) != record["config_hash"]:
        raise ValueError(
            f"{where}: provenance.config_hash {record['config_hash']!r} does not match its config "
            f"({config_hash(record['config'])!r}): the file was edited"
        )
    return dict(record)


__all__ = ["KINDS", "check_provenance", "config_hash", "provenance", "source_commit"]
