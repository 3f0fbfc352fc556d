"""Dependencies: pyproject.toml declares ranges (a user's own torch stays), constraints.txt pins what `make` installs;
between modules, the layering that keeps import cycles out."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parent.parent
# The shard build, in its three stages.
BUILD_MODULES = ("indoordepth.pipeline.planning", "indoordepth.pipeline.processing", "indoordepth.pipeline.writing")


def declared() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extras = [r for group in project["optional-dependencies"].values() for r in group]
    return [Requirement(r) for r in [*project["dependencies"], *extras]]


def pins() -> dict[str, Version]:
    found = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            requirement = Requirement(line)
            [specifier] = requirement.specifier
            assert specifier.operator == "==", f"constraints.txt pins exact versions: {line}"
            found[canonicalize_name(requirement.name)] = Version(specifier.version)
    return found


def test_pyproject_declares_ranges_that_the_pinned_versions_satisfy() -> None:
    pinned = pins()
    for requirement in declared():
        assert all(s.operator not in ("==", "===") for s in requirement.specifier), f"a range, not a pin: {requirement}"
        assert requirement.specifier, f"a lower bound the code needs: {requirement}"
        name = canonicalize_name(requirement.name)
        assert name in pinned, f"{requirement.name} is pinned in constraints.txt"
        assert requirement.specifier.contains(pinned[name]), f"{requirement} admits the tested {pinned[name]}"
    torch = next(r for r in declared() if r.name == "torch")
    assert torch.specifier.contains("2.4.0") and not torch.specifier.contains("2.3.1"), torch


def test_the_installed_versions_are_the_pinned_ones() -> None:
    for name, pinned in pins().items():
        try:
            installed = Version(version(name))
        except PackageNotFoundError:
            assert name == "tensorboard", f"{name} (not an optional extra) is installed"
            continue
        assert installed.public == str(pinned), f"{name} {installed} installed, constraints.txt pins {pinned}"


def test_make_installs_with_the_constraints_and_reinstalls_when_either_file_changes() -> None:
    makefile = (REPO / "Makefile").read_text()
    stamp = re.search(r"^\$\(STAMP\):([^|\n]*)", makefile, re.MULTILINE)
    assert stamp and set(stamp.group(1).split()) == {"pyproject.toml", "constraints.txt"}
    # The onnx extra too: the ONNX export and runtime tests run wherever `make test` does.
    assert "pip install --quiet -c constraints.txt -e '.[dev,onnx]'" in makefile


def imported_modules(path: Path) -> set[str]:
    """Every module a Python file imports from, at any level (TYPE_CHECKING blocks included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
    return found


def test_predict_does_not_reach_into_evaluate_nor_the_manifest_into_build() -> None:
    package = REPO / "indoordepth"
    predict = imported_modules(package / "inference" / "predict.py")
    assert not {m for m in predict if m.startswith("indoordepth.evaluate")}
    manifest = imported_modules(package / "pipeline" / "manifest.py")
    assert not {m for m in manifest if m.startswith(BUILD_MODULES)}


def test_evaluate_reads_test_sets_with_the_reader_alone() -> None:
    """Evaluating never loads the test-set builders (scipy.io, the NYU and ScanNet input readers)."""
    for path in [*(REPO / "indoordepth" / "evaluate").glob("*.py"), REPO / "indoordepth" / "cli" / "eval.py"]:
        assert "indoordepth.pipeline.testset_builders" not in imported_modules(path), path


def test_evaluate_and_inference_load_nothing_of_training() -> None:
    """Scoring and predicting run a trained model without the training code: every module of evaluate/ and
    inference/ and the two commands imported, no indoordepth.training module is loaded (training imports
    them, never the reverse)."""
    code = (
        "import importlib, pkgutil, sys\n"
        "for name in ('indoordepth.evaluate', 'indoordepth.inference'):\n"
        "    package = importlib.import_module(name)\n"
        "    for module in pkgutil.iter_modules(package.__path__, name + '.'):\n"
        "        importlib.import_module(module.name)\n"
        "import indoordepth.cli.eval, indoordepth.cli.predict\n"
        "loaded = sorted(m for m in sys.modules if m.startswith('indoordepth.training'))\n"
        "assert not loaded, f'loaded {loaded}'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_indoor_eval_and_predict_import_nothing_of_training() -> None:
    """The two commands load the depth net and the config its file carries through inference/ alone."""
    cli = REPO / "indoordepth" / "cli"
    for command in ("eval.py", "predict.py"):
        training = {m for m in imported_modules(cli / command) if m.startswith("indoordepth.training")}
        assert training == set(), (command, training)


def test_indoor_prep_starts_without_loading_torch() -> None:
    """build-shards runs on machines without a GPU stack."""
    code = "import sys, indoordepth.cli.prep; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_indoor_predicts_onnx_path_imports_no_torch() -> None:
    """An .onnx model runs on machines without torch (tests/test_onnx.py predicts with one in a subprocess)."""
    code = (
        "import sys, indoordepth.cli.predict, indoordepth.inference.predict, indoordepth.inference.predict_onnx; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_the_preview_pictures_and_point_clouds_import_no_torch() -> None:
    """The shards' preview draws with `pictures`, not with the network code (inference/disparity.py loads torch)."""
    code = (
        "import sys, indoordepth.pipeline.preview, indoordepth.pictures, indoordepth.inference.point_cloud; "
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
