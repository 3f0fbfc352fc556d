"""The suite removes what it creates: pytest deletes a passing test's tmp_path, what the code under test
leaves in the system's temporary folder (the session's own, tests/conftest.py) fails the run past a bound,
and a benchmark stopped by SIGTERM removes its scratch folder."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import pytest

from helpers.paths import REPO
from helpers.processes import wait_for

TESTS = REPO / "tests"
# A throwaway test module for `run_throwaway`: LEAVE bytes left in the temporary folder (a sparse file:
# its size counts, it costs no disk); OTHER a file written meanwhile where another process's /tmp is, and
# a torch.compile cache left in the temporary folder.
THROWAWAY = """
import multiprocessing.util
import os
import tempfile


def test_writes_and_removes_its_files(tmp_path):
    multiprocessing.util.get_temp_dir()  # the process's own folder, removed when it exits
    (tmp_path / "kept_until_it_passes.bin").write_bytes(b"x" * 4096)
    with tempfile.TemporaryDirectory() as folder:
        with open(os.path.join(folder, "removed.bin"), "wb") as removed:
            removed.write(b"x" * 4096)
    leave = int(os.environ["LEAVE"])
    if leave:
        fd, _ = tempfile.mkstemp(suffix=".left")
        os.ftruncate(fd, leave)
        os.close(fd)
    if os.environ.get("OTHER"):
        with open(os.environ["OTHER"], "wb") as other:
            other.truncate(1 << 30)
        cache = os.path.join(tempfile.gettempdir(), "torchinductor_test")  # torch.compile's, as it leaves it
        os.mkdir(cache)
        with open(os.path.join(cache, "headers.bin"), "wb") as headers:
            headers.truncate(1 << 30)
"""


def run_throwaway(tmp_path: Path, leave: int, other: Path | None = None) -> subprocess.CompletedProcess[str]:
    """A pytest session of THROWAWAY with the suite's conftest and pyproject.toml, `tmp_path / "system"` as
    its system temporary folder (where its basetemp goes)."""
    (tmp_path / "system").mkdir(exist_ok=True)
    test_file = tmp_path / "throwaway" / "test_throwaway.py"
    test_file.parent.mkdir(exist_ok=True)
    test_file.write_text(THROWAWAY)
    env = {
        **os.environ,
        "TMPDIR": str(tmp_path / "system"),
        "PYTHONPATH": str(TESTS),
        "LEAVE": str(leave),
        "OTHER": str(other or ""),
    }
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "no:cacheprovider",
            "-p",
            "conftest",
            "-c",
            str(REPO / "pyproject.toml"),
            "--rootdir",
            str(test_file.parent),
            str(test_file),
        ],
        cwd=test_file.parent,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_pytest_deletes_the_tmp_path_of_a_passing_test() -> None:
    options = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert options["tmp_path_retention_policy"] in ("failed", "none")


def test_the_system_temporary_folder_of_the_tests_and_their_subprocesses_is_the_sessions_own(
    session_temporary_folder: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    assert tempfile.gettempdir() == str(session_temporary_folder) == os.environ["TMPDIR"]
    assert session_temporary_folder.parent == tmp_path_factory.getbasetemp()
    child = subprocess.run(
        [sys.executable, "-c", "import tempfile; print(tempfile.gettempdir())"], capture_output=True, text=True
    )
    assert child.stdout.strip() == str(session_temporary_folder)


def test_no_test_names_the_system_temporary_folder_itself() -> None:
    # A test writing to /tmp by name would escape the check: tmp_path and tempfile are the ways.
    named = [
        path.relative_to(TESTS).as_posix()
        for path in sorted([*TESTS.glob("*.py"), *(TESTS / "helpers").glob("*.py")])
        if path.name != Path(__file__).name and re.search(r"""["']/tmp\b""", path.read_text(encoding="utf-8"))
    ]
    assert named == []


def test_a_session_that_leaves_a_large_file_in_its_temporary_folder_fails(tmp_path: Path) -> None:
    done = run_throwaway(tmp_path, leave=17 * 2**20)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "1 passed, 1 error" in done.stdout
    left = r"the suite left 17\.0 MiB in its temporary folder \S+/system_tmp \(at most 16 MiB\): tmp\w+\.left"
    assert re.search(left, done.stdout), done.stdout


def test_a_session_that_removes_what_it_creates_passes_and_leaves_nothing(tmp_path: Path) -> None:
    # Another process's 1 GiB file in the system's /tmp meanwhile is none of the session's business, and
    # torch.compile's cache is removed uncounted.
    done = run_throwaway(tmp_path, leave=0, other=tmp_path / "system" / "another_process.bin")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stdout + done.stderr
    roots = [p for p in (tmp_path / "system").iterdir() if p.name.startswith("pytest-of-")]
    assert len(roots) == 1
    assert [p.name for p in roots[0].iterdir() if p.is_dir()] == []  # its basetemp, deleted


@pytest.mark.slow
def test_a_benchmark_stopped_by_sigterm_removes_its_scratch_folder(tmp_path: Path) -> None:
    benchmark = subprocess.Popen(
        [sys.executable, str(REPO / "benchmarks" / "prep_throughput.py")],
        cwd=REPO,
        env={**os.environ, "TMPDIR": str(tmp_path)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        assert wait_for(lambda: any(tmp_path.iterdir()), 120), "the benchmark makes its scratch folder"
        time.sleep(1.0)  # into the work
        benchmark.send_signal(signal.SIGTERM)
        assert benchmark.wait(60) == 128 + signal.SIGTERM
    finally:
        benchmark.kill()
    assert list(tmp_path.iterdir()) == []
