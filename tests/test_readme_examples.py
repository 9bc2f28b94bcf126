"""The python examples of README.md run as written, so they cannot rot.

The blocks run in order in one namespace, in a temporary working folder (~15 s, most of it the README's
``best_markov_policy`` call on the binding lake). Blocks that need what a test run does not have (a Dask scheduler,
the Safety-Gymnasium venv) or write a long sweep are skipped by name.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)
#: A README block containing one of these is not run here (with the reason).
README_SKIPS = {
    "run_sweep(": "runs a parameter sweep into runs/ (tested in tests/test_sweeps.py)",
    "SafetyGymEnv(": "needs the Safety-Gymnasium Python 3.10 venv (tests/test_safety_gym.py)",
}


def python_blocks(path: Path) -> list[str]:
    return BLOCK.findall(path.read_text(encoding="utf-8"))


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
    runnable = [block for block in blocks if not any(marker in block for marker in README_SKIPS)]
    assert runnable, "README.md has no runnable python block"
    skipped = len(blocks) - len(runnable)
    assert skipped <= len(README_SKIPS) + 1, f"{skipped} README blocks skipped: check README_SKIPS"
    _run(runnable, "README.md", tmp_path, monkeypatch)
