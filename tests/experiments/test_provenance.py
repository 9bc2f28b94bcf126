"""The provenance of saved results names the source they were made from."""

from __future__ import annotations

import shutil
import subprocess

import pytest
from _paths import REPO_ROOT

from clhf_exact.experiments import provenance as pv


@pytest.mark.skipif(shutil.which("git") is None or not (REPO_ROOT / ".git").exists(), reason="needs a git checkout")
def test_a_record_names_the_commit_of_the_checkout_it_was_made_in():
    head = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout
    record = pv.provenance("benchmark", {"case": 1}, {"cases": 1}, smoke=False, command="test")
    assert record["commit"].removesuffix("+dirty") == head.strip()
    dirty = subprocess.run(
        ["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True
    ).stdout
    assert record["commit"].endswith("+dirty") == bool(dirty.strip())
    assert pv.check_provenance({"provenance": record}, "a file")["commit"] == record["commit"]


def test_without_git_or_outside_the_checkout_the_commit_is_none(monkeypatch):
    def missing(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(pv.subprocess, "run", missing)
    assert pv.source_commit() is None
    monkeypatch.undo()

    def elsewhere(command, **kwargs):
        return subprocess.CompletedProcess(command, 0, stdout="/somewhere/else\n", stderr="")

    monkeypatch.setattr(pv.subprocess, "run", elsewhere)
    assert pv.source_commit() is None
