"""The suite's layout: no test file imports another test file or conftest; shared builders live in tests/helpers."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent


def forbidden_imports(source: str) -> list[str]:
    """The modules a file imports that are test files (`test_*`) or `conftest`, as `line: module`."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.ImportFrom):  # relative: `from . import test_x`, `from .conftest import y`
            names = [node.module] if node.module else [alias.name for alias in node.names]
        else:
            continue
        for name in names:
            last = name.split(".")[-1]
            if name.split(".")[0].startswith("test_") or last.startswith("test_") or "conftest" in name.split("."):
                found.append(f"{node.lineno}: {name}")
    return found


def test_the_check_flags_imports_of_test_files_and_conftest() -> None:
    source = (
        "import os\n"
        "from helpers.checkpoints import write_checkpoint\n"
        "from test_eval_cli import random_depth_net\n"
        "import test_predict\n"
        "from conftest import TINY_BUILD\n"
        "def f():\n"
        "    from tests.test_crash_safety import alive\n"
    )
    assert forbidden_imports(source) == [
        "3: test_eval_cli",
        "4: test_predict",
        "5: conftest",
        "7: tests.test_crash_safety",
    ]


def test_no_test_file_or_helper_imports_a_test_file_or_conftest() -> None:
    files = sorted([*TESTS.glob("*.py"), *(TESTS / "helpers").glob("*.py")])
    assert len(files) > 50
    found = {
        str(path.relative_to(TESTS)): imports
        for path in files
        if (imports := forbidden_imports(path.read_text(encoding="utf-8")))
    }
    assert found == {}, f"import the builders from tests/helpers instead: {found}"


def test_the_helpers_are_a_package_without_tests() -> None:
    helpers = TESTS / "helpers"
    assert (helpers / "__init__.py").is_file()
    assert not list(helpers.glob("test_*.py"))
    for path in helpers.glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        tests = [node.name for node in tree.body if isinstance(node, ast.FunctionDef) and node.name.startswith("test")]
        assert tests == [], f"{path.name} defines tests, which pytest would not collect there: {tests}"


def collected(*options: str) -> str:
    """The last line of `pytest --collect-only OPTIONS tests/test_cuda.py`, run as `make test` runs it."""
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--collect-only", *options, "tests/test_cuda.py"],
        cwd=TESTS.parent,
        capture_output=True,
        text=True,
        timeout=300,
    )
    return done.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("options", [(), ("-m", "not slow")], ids=["make test", "make test-fast"])
def test_the_cuda_tests_are_deselected_unless_asked_for(options: tuple[str, ...]) -> None:
    assert collected(*options).startswith("no tests collected (5 deselected)")


@pytest.mark.slow
def test_the_cuda_tests_are_collected_when_asked_for() -> None:
    assert collected("-m", "cuda").startswith("5 tests collected")


def test_make_test_runs_every_test_and_test_fast_leaves_out_the_slow_ones() -> None:
    makefile = (TESTS.parent / "Makefile").read_text()
    assert "\ntest: $(STAMP)\n\t$(BIN)/python -m pytest\n" in makefile
    assert '\ntest-fast: $(STAMP)\n\t$(BIN)/python -m pytest -m "not slow"\n' in makefile
