"""indoor-prep's options, generated from the build's config fields: the same flags and defaults as
written by hand before, `build-shards --config FILE` under the command line, and unique field names."""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from indoordepth.cli import prep
from indoordepth.errors import IndoorDepthError
from indoordepth.machine import available_cpus
from indoordepth.options import field_option, flag_of, option, section_fields
from indoordepth.pipeline.planning import PrepConfig, RunOptions, SceneSelection
from indoordepth.pipeline.splits import NYU_TEST_RAW_RGB
from indoordepth.pipeline.testset_builders import SCANNET_TEST_LIST
from indoordepth.synthetic import world

# The options of each subcommand as they were declared by hand: flag → parsed default (build-shards' footage
# options first), and the --config FILE every command takes.
BUILD_SHARDS = {
    "--source": "nyu",
    "--crop": None,
    "--static-threshold": 1.0,
    "--intrinsics": None,
    "--field-of-view": 60.0,
    "--max-time-difference": 0.02,
    "--fps": 30.0,
    "--scenes": None,
    "--exclude-scenes": str(NYU_TEST_RAW_RGB),
    "--stride": 5,
    "--source-offset": 10,
    "--with-depth": False,
    "--compression": "lzf",
    "--shard-frames": 2000,
    "--superpixel-resolution": "320x256",
    "--max-lines": 255,
    "--workers": 0,
    "--partition": (1, 1),
    "--hash-inputs": False,
    "--strict": False,
    "--no-progress": False,
}
WRITE = {"--compression": "lzf", "--force": False, "--no-progress": False}
EXPECTED = {
    ("build-shards",): {"--config": None, **BUILD_SHARDS},
    ("merge",): {"--config": None, "--into": None},
    ("build-testset", "nyu"): {"--config": None, "--labeled": None, "--splits": None, **WRITE},
    ("build-testset", "scannet"): {"--config": None, "--root": None, "--list": SCANNET_TEST_LIST, **WRITE},
    ("make-demo",): {
        "--config": None,
        "--scenes": 256,
        "--frames": 3,
        "--test-scenes": 8,
        "--test-frames": 6,
        "--seed": 0,
        "--preset": "steady",
        "--frame-step": 6,
        "--render-step": 2,
        "--workers": available_cpus(),
        "--no-progress": False,
    },
}


def subparser(words: tuple[str, ...]) -> argparse.ArgumentParser:
    parser: argparse.ArgumentParser = prep.build_parser()
    for word in words:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[word]
    return parser


@pytest.mark.parametrize("words", list(EXPECTED))
def test_the_generated_flags_are_the_hand_written_ones(words: tuple[str, ...]) -> None:
    parser = subparser(words)
    flags = [s for a in parser._actions for s in a.option_strings if s.startswith("--") and s != "--help"]
    assert flags == list(EXPECTED[words])


SECTIONS = {
    ("build-shards",): prep.BUILD_SECTIONS,
    ("merge",): prep.MERGE_SECTIONS,
    ("build-testset", "nyu"): prep.NYU_TESTSET_SECTIONS,
    ("build-testset", "scannet"): prep.SCANNET_TESTSET_SECTIONS,
    ("make-demo",): prep.DEMO_SECTIONS,
}


@pytest.mark.parametrize("words", list(EXPECTED))
def test_the_fields_defaults_are_the_hand_written_flags_defaults(words: tuple[str, ...]) -> None:
    defaults = {}
    for _, f in section_fields(SECTIONS[words]).values():
        if field_option(f) is None:  # no flag: set in a config file only (e.g. the Felzenszwalb sigma)
            continue
        value = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        flag = flag_of(f)
        if not flag.startswith("--") or flag == "--config":  # a positional, or the options file
            continue
        # --no-progress defaulted to False (progress on); the field is progress, True.
        defaults[flag] = None if value is dataclasses.MISSING else (not value if flag.startswith("--no-") else value)
    assert defaults == {k: v for k, v in EXPECTED[words].items() if k != "--config"}


def build_values(args: list[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> dict[str, Any]:
    """The config, run options and scene filters that build-shards hands to the build for `args`."""
    seen: dict[str, Any] = {}

    def fake_build(root: Path, out: Path, config: PrepConfig, options: RunOptions, include: Any, exclude: Any) -> Any:
        seen.update(config=config, options=options, include=include, exclude=exclude)
        raise IndoorDepthError("stop")

    monkeypatch.setattr(prep, "build_shards", fake_build)
    assert prep.main(["build-shards", str(tmp_path / "raw"), str(tmp_path / "out"), *args]) == 1
    return seen


def test_the_defaults_reach_the_build_as_before(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    seen = build_values([], monkeypatch, tmp_path)
    assert seen["config"] == PrepConfig()
    assert seen["options"] == RunOptions()
    assert seen["include"] is None
    assert seen["exclude"].reason == f"held out: in the 654 test list ({NYU_TEST_RAW_RGB.name})"
    assert SceneSelection().exclude_scenes == BUILD_SHARDS["--exclude-scenes"]


def test_every_build_flag_fills_its_field(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    scenes = tmp_path / "scenes.txt"
    scenes.write_text("bedroom_0001\n")
    args = ["--scenes", str(scenes), "--exclude-scenes", "none", "--stride", "3", "--source-offset", "2"]
    args += ["--with-depth", "--compression", "gzip", "--shard-frames", "9", "--superpixel-resolution", "160x128"]
    args += ["--max-lines", "7", "--workers", "3", "--partition", "2/4", "--hash-inputs", "--strict", "--no-progress"]
    seen = build_values(args, monkeypatch, tmp_path)
    config, options = seen["config"], seen["options"]
    assert (config.sampling.stride, config.sampling.source_offset) == (3, 2)
    assert (config.with_depth, config.compression, config.shard_frames) == (True, "gzip", 9)
    assert (config.superpixels.resolution, config.lines.max_lines) == ("160x128", 7)
    assert options == RunOptions(workers=3, partition=(2, 4), hash_inputs=True, strict=True, progress=False)
    assert seen["include"].names == {"bedroom_0001"} and seen["include"].reason == f"not in --scenes {scenes}"
    assert seen["exclude"] is None


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_a_config_file_sets_the_build_and_flags_override_it(
    suffix: str, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    recipe = tmp_path / f"recipe{suffix}"
    values = {"sampling": {"stride": 2, "source_offset": 3}, "max_lines": 10, "with_depth": True, "partition": "1/2"}
    recipe.write_text(json.dumps(values))  # JSON is YAML too
    seen = build_values(["--config", str(recipe), "--stride", "4"], monkeypatch, tmp_path)
    config = seen["config"]
    assert (config.sampling.stride, config.sampling.source_offset) == (4, 3)
    assert (config.lines.max_lines, config.with_depth, seen["options"].partition) == (10, True, (1, 2))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("strides: 2\n", "bad.yaml: unknown option(s) strides"),
        ("sampling:\n  stride: 0\n", "bad.yaml: stride: must be >= 1, got 0"),
        ("compression: zip\n", "bad.yaml: compression must be one of"),
        ("with_depth: 1\n", "bad.yaml: with_depth must be true or false, got 1"),
        ("- stride\n", "bad.yaml: a config file must hold a mapping"),
    ],
)
def test_a_bad_config_file_is_one_line_naming_it(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert prep.main(["build-shards", str(tmp_path / "raw"), str(tmp_path / "out"), "--config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"indoor-prep build-shards: error: {bad.parent}/{message}"), err
    assert err.count("\n") == 1


def test_the_demo_recipe_is_the_old_demo_options(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    old = ["--with-depth", "--stride", "1", "--source-offset", str(world.DEMO_SOURCE_OFFSET)]
    old += ["--superpixel-resolution", "160x128"]
    recipe = build_values(["--config", str(world.demo_build_config())], monkeypatch, tmp_path)
    assert recipe == build_values(old, monkeypatch, tmp_path)


def test_a_missing_demo_recipe_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(world, "DEMO_BUILD_CONFIG", Path("configs") / "no_such_recipe.yaml")
    with pytest.raises(world.WorldError, match="no_such_recipe.yaml: the demo's build-shards config is missing"):
        world.demo_build_config()


@dataclass(frozen=True)
class _Sampling:
    stride: int = option(5, help="a")


@dataclass(frozen=True)
class _Other:
    stride: int = option(1, help="b")


def test_field_names_shared_by_two_sections_of_one_command_are_refused() -> None:
    with pytest.raises(ValueError, match="'stride' is in both section 'sampling' and 'other'"):
        section_fields({"sampling": _Sampling, "other": _Other})
    assert set(section_fields(prep.BUILD_SECTIONS)) >= {"stride", "resolution", "max_lines", "workers", "scenes"}
