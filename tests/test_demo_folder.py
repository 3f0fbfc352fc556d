"""The demo's output folder (`python -m indoordepth.demo OUT`): only an earlier demo's output is replaced,
anything else is refused unless --force, and a file or a link as OUT is one line; nothing is touched
before the folder is known to be OUT's to replace."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import pytest

from indoordepth.demo import run as demo
from indoordepth.demo.run import MARKER, demo_folder, main

# The options of a tiny demo, as tests/test_demo.py runs it.
TINY = ["--scenes", "2", "--steps", "2", "--batch-size", "2", "--image-size", "64x64"]
# What the marker says while this process's demo holds it (and after).
HOLDER = f"python -m indoordepth.demo (pid {os.getpid()})"


def tree(folder: Path) -> dict[str, str]:
    """Every entry under `folder`, its relative path → its content (files), its target (links) or "/"."""
    found = {}
    for path in sorted(folder.rglob("*")):
        name = path.relative_to(folder).as_posix()
        found[name] = f"-> {os.readlink(path)}" if path.is_symlink() else "/" if path.is_dir() else path.read_text()
    return found


def earlier_output(out: Path, marker: bool = True) -> Path:
    """A folder as a demo leaves it: its outputs, an atomic write's temporary, and the marker (or, from before
    the marker, only its summary.json)."""
    (out / "run" / "eval").mkdir(parents=True)
    (out / "run" / "metrics.jsonl").write_text("{}\n")
    (out / "report.md").write_text("# indoordepth demo report\n")
    (out / "summary.json").write_text(json.dumps({"format": "indoordepth-demo-summary"}))
    (out / ".summary.json.x1y2z3.tmp").write_text("")
    if marker:
        (out / MARKER).write_text("")
    return out


@pytest.fixture
def stages(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, str]]:
    """The demo's stages replaced by one that records what OUT holds when they start and writes report.md."""
    seen: list[dict[str, str]] = []

    def run_demo(args: argparse.Namespace, world_args: list[str]) -> None:
        seen.append(tree(args.out))
        (args.out / "report.md").write_text("new\n")

    monkeypatch.setattr(demo, "run_demo", run_demo)
    return seen


def thesis_folder(tmp_path: Path) -> Path:
    out = tmp_path / "work"
    (out / "precious").mkdir(parents=True)
    (out / "precious" / "thesis.txt").write_text("three years\n")
    return out


def test_a_folder_that_is_not_a_demos_output_is_refused_and_left_as_it_was(
    tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    out = thesis_folder(tmp_path)
    assert main([str(out)]) == 1
    assert capsys.readouterr().err == (
        f"demo: error: {out}: exists and is not an earlier demo's output (it holds precious, which the demo does "
        "not write); give a new or empty folder, or add --force to delete what it holds\n"
    )
    assert tree(out) == {"precious": "/", "precious/thesis.txt": "three years\n"} and stages == []


def test_a_demos_output_with_something_else_in_it_is_refused(
    tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    out = earlier_output(tmp_path / "demo_out")
    (out / "notes.txt").write_text("mine\n")
    before = tree(out)
    assert main([str(out)]) == 1
    assert "(it holds notes.txt, which the demo does not write)" in capsys.readouterr().err
    assert tree(out) == before and stages == []


def test_a_folder_of_demo_names_without_the_marker_or_summary_is_refused(
    tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    (out / "run").mkdir(parents=True)  # somebody's own training run, named as the demo names its run
    (out / "run" / "metrics.jsonl").write_text("{}\n")
    assert main([str(out)]) == 1
    assert f"(it has neither the demo's {MARKER} nor its summary.json)" in capsys.readouterr().err
    assert (out / "run" / "metrics.jsonl").is_file() and stages == []


@pytest.mark.parametrize("marker", [True, False], ids=["marked", "from before the marker"])
def test_an_earlier_demos_output_is_replaced(tmp_path: Path, stages: list, marker: bool) -> None:
    out = earlier_output(tmp_path / "demo_out", marker)
    assert main([str(out)]) == 0
    assert stages == [{MARKER: HOLDER}]  # the stages start in a folder holding only the marker
    assert tree(out) == {MARKER: HOLDER, "report.md": "new\n"}


def test_make_demo_twice_in_a_row_replaces_the_first_output(tmp_path: Path, stages: list) -> None:
    out = tmp_path / "demo_out"
    assert main([str(out)]) == 0 and main([str(out)]) == 0
    assert stages == [{MARKER: HOLDER}, {MARKER: HOLDER}]


def test_an_interrupted_demos_folder_is_replaced(tmp_path: Path, stages: list) -> None:
    out = tmp_path / "demo_out"
    (out / "world" / "raw").mkdir(parents=True)  # killed while make-demo rendered
    (out / MARKER).write_text("python -m indoordepth.demo (pid 1)")
    assert main([str(out)]) == 0 and stages == [{MARKER: HOLDER}]


def test_force_replaces_any_folder(tmp_path: Path, stages: list) -> None:
    out = thesis_folder(tmp_path)
    assert main([str(out), "--force"]) == 0
    assert stages == [{MARKER: HOLDER}] and not (out / "precious").exists()


@pytest.mark.parametrize("where", [".", "inside"])
def test_force_refuses_a_folder_that_holds_the_current_folder(
    where: str, tmp_path: Path, stages: list, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = thesis_folder(tmp_path)
    monkeypatch.chdir(out if where == "." else out / "precious")
    assert main([str(out), "--force"]) == 1
    assert capsys.readouterr().err == (
        f"demo: error: {out}: holds the current folder, which --force would delete; give another folder\n"
    )
    assert (out / "precious" / "thesis.txt").is_file() and stages == []


def test_force_refuses_a_folder_that_holds_the_code(
    stages: list, monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([str(demo.CODE), "--force"]) == 1
    assert capsys.readouterr().err.startswith(f"demo: error: {demo.CODE}: holds the code ({demo.CODE}), which")
    assert stages == []


@pytest.mark.parametrize("kind", ["file", "link to a folder", "dangling link", "link to a file"])
def test_a_file_or_a_symbolic_link_as_out_is_one_line_and_left_as_it_was(
    kind: str, tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    target = thesis_folder(tmp_path)
    out = tmp_path / "out"
    if kind == "file":
        out.write_text("not a folder\n")
    else:
        out.symlink_to(
            {"link to a folder": target, "dangling link": tmp_path / "gone"}.get(kind, target / "precious/thesis.txt")
        )
    before = tree(tmp_path)
    for force in ([], ["--force"]):
        assert main([str(out), *force]) == 1
        expected = (
            f"{out}: not a folder (a file is there); give a new folder or an earlier demo's output"
            if kind == "file"
            else f"{out}: a symbolic link (to {os.readlink(out)}); give the folder itself"
        )
        assert capsys.readouterr().err == f"demo: error: {expected}\n"
    assert tree(tmp_path) == before and stages == []


def test_out_inside_a_file_is_one_line(tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    assert main([str(tmp_path / "file" / "demo_out")]) == 1
    assert capsys.readouterr().err == f"demo: error: {tmp_path / 'file' / 'demo_out'}: cannot write (Not a directory)\n"


def test_a_second_demo_into_the_folder_a_demo_is_writing_is_refused(
    tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo_out"
    with demo_folder(out, force=False):
        (out / "report.md").write_text("being written\n")
        for force in ([], ["--force"]):
            assert main([str(out), *force]) == 1
            assert capsys.readouterr().err == (
                f"demo: error: {out}: another demo is writing this folder ({HOLDER}); wait for it to end, or give "
                "another folder\n"
            )
        assert (out / "report.md").read_text() == "being written\n"
    assert stages == []


def test_an_empty_out_is_the_current_folder_and_refused_unless_it_is_a_demos_output(
    tmp_path: Path, stages: list, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    out = thesis_folder(tmp_path)
    monkeypatch.chdir(out)
    assert main([""]) == 1
    assert "demo: error: .: exists and is not an earlier demo's output (it holds precious" in capsys.readouterr().err
    assert (out / "precious" / "thesis.txt").is_file() and stages == []


def test_a_marker_that_is_a_link_is_removed_never_written_through(tmp_path: Path, stages: list) -> None:
    victim = tmp_path / "notes.txt"
    victim.write_text("mine\n")
    out = earlier_output(tmp_path / "demo_out", marker=False)
    (out / MARKER).symlink_to(victim)
    assert main([str(out)]) == 0
    assert victim.read_text() == "mine\n" and stages == [{MARKER: HOLDER}]


@pytest.mark.parametrize("option", ["--threads", "--scenes"])
def test_a_count_below_one_is_refused_before_out_is_touched(
    option: str, tmp_path: Path, stages: list, capsys: pytest.CaptureFixture[str]
) -> None:
    out = earlier_output(tmp_path / "demo_out")
    before = tree(out)
    with pytest.raises(SystemExit) as exit_:
        main([str(out), option, "0"])
    assert exit_.value.code == 2 and f"argument {option}: must be >= 1, got 0" in capsys.readouterr().err
    assert tree(out) == before and stages == []


@pytest.mark.slow
def test_the_demo_replaces_an_earlier_output_with_one_it_knows_as_its_own(tmp_path: Path) -> None:
    out = earlier_output(tmp_path / "demo_out")
    assert main([str(out), *TINY]) == 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 2
    assert not (out / ".summary.json.x1y2z3.tmp").exists() and (out / "run" / "metrics.jsonl").read_text() != "{}\n"
    assert demo.not_demo_output(out, os.listdir(out)) is None  # all it wrote: the next demo replaces it
