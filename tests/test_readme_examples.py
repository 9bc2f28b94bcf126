"""The python examples of README.md and of the docs pages run as written, so they cannot rot.

README.md's blocks run in order in one namespace; each docs page's blocks run in order in a namespace of their own
(a page is self-contained: its first block imports what it needs), in a temporary working folder. Blocks that need
what a test run does not have (a Dask scheduler, the Safety-Gymnasium venv) or write a long sweep are skipped by
name; a page that needs an optional package (stormpy) is skipped without it.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from _paths import REPO_ROOT

pytestmark = pytest.mark.integration

REPOSITORY = REPO_ROOT
DOCS = REPOSITORY / "docs"
BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)
#: A block containing one of these is not run here (with the reason).
SKIPS = {
    "run_sweep(": "runs a parameter sweep into runs/ (tested in tests/test_sweeps.py)",
    "SafetyGymEnv(": "needs the Safety-Gymnasium Python 3.10 venv (tests/envs/test_safety_gym.py)",
}
#: A page whose blocks contain the key needs the module named by the value.
NEEDS = {"import stormpy": "stormpy"}
#: The pages the README's examples moved to: each must keep runnable python blocks.
PAGES_WITH_EXAMPLES = {
    "guide/layered-mdp.md",
    "guide/results.md",
    "guide/gymnasium.md",
    "guide/frozenlake.md",
    "storm.md",
}


def python_blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text(encoding="utf-8"))


def runnable(blocks: list[str]) -> list[str]:
    return [block for block in blocks if not any(marker in block for marker in SKIPS)]


def docs_pages() -> list[Path]:
    """The docs' Markdown pages with python blocks (not the build output or the copied notebooks)."""
    pages = [
        path
        for path in sorted(DOCS.rglob("*.md"))
        if not {"_build", "notebooks"} & set(path.relative_to(DOCS).parts[:-1]) and python_blocks(path)
    ]
    return pages


def _run(blocks: list[str], where: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": "__examples__"}
    for index, block in enumerate(blocks):
        try:
            exec(compile(block, f"{where} python block {index}", "exec"), namespace)
        except Exception as error:  # noqa: BLE001 - re-raised with the block that failed
            raise AssertionError(f"{where}, python block {index} failed: {error!r}\n{block}") from error


def test_readme_examples_run(tmp_path, monkeypatch):
    pytest.importorskip("gymnasium")
    blocks = python_blocks(REPOSITORY / "README.md")
    kept = runnable(blocks)
    assert kept, "README.md has no runnable python block"
    assert len(blocks) - len(kept) <= len(SKIPS) + 1, f"{len(blocks) - len(kept)} README blocks skipped: check SKIPS"
    _run(kept, "README.md", tmp_path, monkeypatch)


def test_the_pages_the_readme_examples_moved_to_keep_them():
    found = {path.relative_to(DOCS).as_posix(): len(runnable(python_blocks(path))) for path in docs_pages()}
    missing = {page for page in PAGES_WITH_EXAMPLES if not found.get(page)}
    assert not missing, f"docs pages without runnable python blocks: {sorted(missing)} (found {found})"


@pytest.mark.parametrize("path", docs_pages(), ids=lambda path: path.relative_to(DOCS).as_posix())
def test_docs_examples_run(path, tmp_path, monkeypatch):
    pytest.importorskip("gymnasium")
    blocks = runnable(python_blocks(path))
    if not blocks:
        pytest.skip(f"every python block of {path.name} needs what a test run lacks: {sorted(SKIPS.values())}")
    for marker, module in NEEDS.items():
        if any(marker in block for block in blocks):
            pytest.importorskip(module)
    _run(blocks, f"docs/{path.relative_to(DOCS).as_posix()}", tmp_path, monkeypatch)
