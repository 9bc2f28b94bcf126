"""The public API is annotated: every public function and method of every public module states the types of its
parameters and of its return (mypy, run by .ci/run, then checks them against the bodies and the callers)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from _paths import REPO_ROOT

PACKAGE = REPO_ROOT / "clhf_exact"


def public_modules() -> list[Path]:
    return sorted(
        path
        for path in PACKAGE.rglob("*.py")
        if not any(part.startswith("_") and part != "__init__.py" for part in path.relative_to(PACKAGE).parts)
    )


def unannotated(source: str) -> list[str]:
    """``name: missing`` for each public function or method of ``source`` with an unannotated parameter (self and cls
    aside) or return (``__init__`` aside)."""
    found = []

    def visit(body: list[ast.stmt], prefix: str, in_class: bool) -> None:
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit(node.body, f"{prefix}{node.name}.", True)
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if node.name.startswith("_") and node.name != "__init__":
                    continue
                arguments = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
                if in_class and arguments and arguments[0].arg in ("self", "cls"):
                    arguments = arguments[1:]
                missing = [argument.arg for argument in arguments if argument.annotation is None]
                missing += [
                    f"*{extra.arg}"
                    for extra in (node.args.vararg, node.args.kwarg)
                    if extra is not None and extra.annotation is None
                ]
                if node.returns is None and node.name != "__init__":
                    missing.append("return")
                if missing:
                    found.append(f"{prefix}{node.name}: {', '.join(missing)}")

    visit(ast.parse(source).body, "", False)
    return found


def test_the_finder_sees_a_missing_annotation_and_its_absence():
    source = (
        "def f(x, y: int) -> int: ...\n"
        "def g(x: int): ...\n"
        "def _private(x): ...\n"
        "class C:\n"
        "    def m(self, z) -> None: ...\n"
        "    def n(self, *args: int, **kw) -> None: ...\n"
        "def h(x: int, *, y: str = '') -> None: ...\n"
    )
    assert unannotated(source) == ["f: x", "g: return", "C.m: z", "C.n: *kw"]


@pytest.mark.parametrize("path", public_modules(), ids=lambda path: str(path.relative_to(PACKAGE)))
def test_every_public_function_is_annotated(path):
    missing = unannotated(path.read_text(encoding="utf-8"))
    assert not missing, f"{path.relative_to(PACKAGE)}: unannotated public API: {missing}"
