"""Where the repository is, for the tests that read its files (README, docs, notebooks, pyproject.toml, the source).

One place instead of ``Path(__file__).parents[n]`` in each module: a test module's depth below ``tests/`` is its
sub-folder's, this file's is fixed. Imported as ``from _paths import REPO_ROOT`` (``tests/`` is on ``sys.path``
through ``pythonpath`` in ``[tool.pytest.ini_options]``).
"""

from __future__ import annotations

from pathlib import Path

#: The repository root: the folder holding ``tests/``, ``clhf_exact/``, ``docs/`` and ``pyproject.toml``.
REPO_ROOT = Path(__file__).resolve().parents[1]
