"""A newcomer's first steps: the set-up the README shows, worker defaults, help texts that say what to type."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

import indoordepth.config as config_mod
from indoordepth.cli.config_options import options_values
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.prep import BUILD_SECTIONS
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.config import TrainConfig
from indoordepth.synthetic.world import DEFAULT_FRAMES, DEMO_BUILD_CONFIG, DEMO_SOURCE_OFFSET, demo_build_config

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()
TROUBLESHOOTING = (REPO / "docs" / "troubleshooting.md").read_text()
COMMANDS = [
    (prep_cli, []),
    (prep_cli, ["build-shards"]),
    (prep_cli, ["verify"]),
    (prep_cli, ["merge"]),
    (prep_cli, ["preview"]),
    (prep_cli, ["build-testset"]),
    (prep_cli, ["build-testset", "nyu"]),
    (prep_cli, ["build-testset", "scannet"]),
    (prep_cli, ["make-demo"]),
    (train_cli, []),
    (train_cli, ["export"]),
    (eval_cli, []),
    (predict_cli, []),
]


def help_text(command, words: list[str], capsys: pytest.CaptureFixture) -> str:
    with pytest.raises(SystemExit) as exit_:
        command([*words, "--help"])
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse's line wrapping undone


def section(title: str, text: str = README) -> str:
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_the_readme_set_up_installs_and_activates_the_virtualenv() -> None:
    setup = section("Set up")
    assert "make install" in setup and ". .venv/bin/activate" in setup
    assert re.search(r"^install: ", (REPO / "Makefile").read_text(), re.MULTILINE)


def test_the_default_number_of_loader_workers_is_at_most_the_cpu_count(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(config_mod, "available_cpus", lambda: 1)
    assert TrainConfig().runtime.workers == 1
    monkeypatch.setattr(config_mod, "available_cpus", lambda: 64)
    assert TrainConfig().runtime.workers == 4


def test_make_demo_help_gives_the_build_shards_options_its_worlds_need(capsys: pytest.CaptureFixture) -> None:
    text = help_text(prep_cli, ["make-demo"], capsys)
    assert f"indoor-prep build-shards OUT/raw SHARDS --config {DEMO_BUILD_CONFIG}" in text
    assert 2 * DEMO_SOURCE_OFFSET + 1 <= DEFAULT_FRAMES, "a sample in every scene of the default world"
    # The rule it states covers what `make demo` runs.
    assert "sources ±K frames with 2K + 1 ≤ --frames" in text
    recipe = options_values(demo_build_config(), {}, BUILD_SECTIONS)["sampling"]
    assert recipe["stride"] == 1 and recipe["source_offset"] == DEMO_SOURCE_OFFSET
    assert (
        "indoor-prep build-testset nyu --labeled OUT/labeled/nyu_depth_v2_labeled.mat --splits OUT/labeled/splits.mat"
    ) in text
    assert "…" not in text


def test_help_texts_cite_only_files_that_are_in_the_repository(capsys: pytest.CaptureFixture) -> None:
    top = {p.name for p in REPO.iterdir() if p.is_dir() and not p.name.startswith(".")}
    cited = set()
    for command, words in COMMANDS:
        text = help_text(command, words, capsys)
        # Documents cited as "NAME §N" (e.g. a spec) must exist too.
        for name in re.findall(r"\b([A-Z][A-Z_]+)(?:\.md)? §", text):
            assert list(REPO.glob(f"{name}*")), f"{' '.join(words) or command.__module__} cites {name}"
        for path in re.findall(r"(?<![\w/.<-])([\w.-]+(?:/[\w.-]+)+\.(?:py|txt|yaml|md|sh|json))\b", text):
            if path.split("/", 1)[0] in top or path.startswith("/"):
                cited.add(path)
    assert cited, "the help texts cite files (configs/…, data_manifests/…, benchmarks/…)"
    missing = sorted(p for p in cited if not (REPO / p).exists())
    assert not missing, missing


def test_partition_shows_a_readable_default(capsys: pytest.CaptureFixture) -> None:
    assert "join with merge (default: 1/1)" in help_text(prep_cli, ["build-shards"], capsys)


def printed_texts() -> list[str]:
    """Every string literal of the package; an f-string's fields become NUL, implicit concatenation is joined."""
    texts = []
    for path in (REPO / "indoordepth").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.JoinedStr):
                texts.append("".join(v.value if isinstance(v, ast.Constant) else "\0" for v in node.values))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                texts.append(node.value)
    return texts


@pytest.mark.slow
def test_every_troubleshooting_message_is_one_the_commands_print() -> None:
    rows = re.findall(r"^\| `([^`]+)`", section("Messages", TROUBLESHOOTING), re.MULTILINE)
    assert len(rows) >= 15
    texts = printed_texts()
    for message in rows:
        # The fixed parts between the variable ones (…) and the separators that join a message's pieces.
        fragments = [f.strip(" :;,()") for f in re.split(r"…|: |; |, ", message) if len(f.strip(" :;,()")) >= 4]
        assert fragments, message
        for fragment in fragments:
            assert any(fragment in text for text in texts), (
                f"docs/troubleshooting.md message {message!r}: {fragment!r} is printed nowhere"
            )
