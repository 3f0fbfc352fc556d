"""`--config FILE` of indoor-train and indoor-prep build-shards, as a careless or hostile user writes
it: bounded, unambiguous, read by the parser its name or text says, paths from its own folder, and
every refusal one line naming the file and the key."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from indoordepth.cli import eval as eval_cli
from indoordepth.cli import prep, train
from indoordepth.cli.config_options import ConfigFileError, command_options
from indoordepth.config import read_config_file, resolve_config
from indoordepth.demo import run as demo
from indoordepth.options import read_options_file, section_fields


def prep_error(config: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """The one error line of `indoor-prep build-shards RAW OUT --config CONFIG` (exit 1)."""
    assert prep.main(["build-shards", str(tmp_path / "raw"), str(tmp_path / "out"), "--config", str(config)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("indoor-prep build-shards: error: "), lines
    return lines[0].removeprefix("indoor-prep build-shards: error: ")


def train_error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one error line of `indoor-train ARGS` (exit 1)."""
    assert train.main(args) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("indoor-train: error: "), lines
    return lines[0].removeprefix("indoor-train: error: ")


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# A "billion laughs" inside a known key: 9**9 strings once its aliases are expanded (the took 51 s
# and 2 GB before a MemoryError).
LAUGHS = "\n".join(
    [
        "stride:",
        '  - &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]',
        *(f"  - &{n} [{','.join([f'*{p}'] * 9)}]" for p, n in zip("abcdefgh", "bcdefghi", strict=True)),
    ]
)


def test_a_yaml_billion_laughs_is_refused_at_once_naming_the_alias(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "laughs.yaml", LAUGHS)
    start = time.perf_counter()
    message = prep_error(config, tmp_path, capsys)
    assert time.perf_counter() - start < 2
    assert message == f"{config}: line 3: YAML aliases (*a) are not read in a config; write the value out"


def test_a_config_larger_than_the_bound_is_refused_without_reading_it_all(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    big = write(tmp_path / "big.yaml", "# padding\n" * 30_000)
    assert prep_error(big, tmp_path, capsys).startswith(f"{big}: larger than 256 KiB, too large for a config")
    assert prep_error(Path("/dev/zero"), tmp_path, capsys).startswith("/dev/zero: larger than 256 KiB")


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("dup.yaml", "stride: 1\nsource_offset: 2\nstride: 3\n", "line 3: stride is given twice; keep one"),
        ("dup.json", '{"stride": 1, "stride": 3}', "stride is given twice; keep one"),
        (
            "both.yaml",
            "stride: 1\nsampling:\n  stride: 3\n",
            "stride is given twice, at the top and in section sampling",
        ),
        ("both.json", '{"sampling": {"stride": 3}, "stride": 1}', "stride is given twice, at the top and in section"),
        ("nested.yaml", "sampling:\n  stride: 1\n  stride: 2\n", "line 3: stride is given twice; keep one"),
    ],
)
def test_an_option_given_twice_is_refused_naming_it(
    name: str, text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / name, text)
    assert prep_error(config, tmp_path, capsys).startswith(f"{config}: {message}")


def test_an_option_given_twice_to_indoor_train_is_refused_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "c.yaml", "lr: 1.0e-4\noptim:\n  lr: 3.0e-4\n")
    message = train_error(["--config", str(config)], capsys)
    assert message == f"{config}: lr is given twice, at the top and in section optim; keep one"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("stride: [1, 2]\n", "stride takes one value, not a list; got [1, 2]"),
        ("max_lines: 2.5\n", "max_lines must be an integer, got 2.5"),
        ("sampling: 1\n", "sampling is a section of options (stride, source_offset), not a value: write them"),
        ("lines:\n  stride: 2\n", "stride is an option of section sampling, not of lines"),
        ("strde: 2\n", "unknown option(s) strde (did you mean stride?)"),
        ("1: 2\n", "line 1: the key 1 is not an option name"),
        ("null: 2\n", "line 1: the key null (an empty key) is not an option name"),
        ("compression: no\n", "compression needs a text, got False (YAML reads a bare yes/no/on/off as true/false"),
        ("sampling:\n\tstride: 2\n", "not valid YAML (read as YAML: its suffix is .yaml): line 2, column 1: while"),
        ("a: 1\n---\nb: 2\n", "not valid YAML (read as YAML: its suffix is .yaml): line 2, column 1: expected a"),
        ("<<: {stride: 1}\nsource_offset: 2\n", "line 1: merge keys (<<) are not read in a config"),
        ("a: [[[[[[[[[1]]]]]]]]]\n", "line 1: nested deeper than 8 levels"),
    ],
)
def test_a_build_config_mistake_is_said_in_the_users_words(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "c.yaml", text)
    assert prep_error(config, tmp_path, capsys).startswith(f"{config}: {message}")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("optim: 3\n", "optim is a section of options (batch_size, epochs, lr, pose_lr, …), not a value"),
        ("lr: [1, 2]\n", "lr takes one value, not a list; got [1, 2]"),
        ("lr: -1\n", "lr must be a finite number > 0, got -1.0"),
        ("device: off\n", "device needs a text, got False (YAML reads a bare yes/no/on/off as true/false"),
        ("data:\n  data: {shards: [x]}\n", "data is a section, and sections do not nest (it is inside data)"),
        ("image_size: 64x64\n", "unknown option(s) image_size (--image-size is the option of image_width and"),
    ],
)
def test_a_training_config_mistake_is_said_in_the_users_words(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "c.yaml", text)
    assert train_error(["--config", str(config), "--run", str(tmp_path / "run")], capsys).startswith(
        f"{config}: {message}"
    )
    assert not (tmp_path / "run").exists()


def test_a_json_nan_from_a_config_is_refused_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "c.json", '{"optim": {"lr": NaN}}')
    assert train_error(["--config", str(config)], capsys) == f"{config}: lr must be a finite number > 0, got nan"


def test_the_parser_is_chosen_by_a_suffix_of_any_case_or_by_the_text(tmp_path: Path) -> None:
    assert read_config_file(write(tmp_path / "upper.YAML", "lr: 2.0e-4\n")) == {"lr": 2e-4}
    assert read_config_file(write(tmp_path / "recipe.txt", "lr: 2.0e-4\n")) == {"lr": 2e-4}
    assert read_config_file(write(tmp_path / "recipe.cfg", '{"lr": 2e-4}')) == {"lr": 2e-4}
    assert read_config_file(write(tmp_path / "UPPER.JSON", '{"lr": 2e-4}')) == {"lr": 2e-4}


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        (
            "r.json",
            "stride: 1\n",
            "not valid JSON (read as JSON: its suffix is .json): line 1, column 1: Expecting value",
        ),
        ("r.txt", "stride: [1\n", "not valid YAML (read as YAML: its suffix .txt is not .json and it does not start"),
        ("r.cfg", '{"stride": 1,}', "not valid JSON (read as JSON: it starts with '{'): line 1, column 14:"),
    ],
)
def test_an_invalid_config_says_which_parser_read_it_and_why(
    name: str, text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / name, text)
    assert prep_error(config, tmp_path, capsys).startswith(f"{config}: {message}")


def test_relative_paths_in_a_training_config_are_read_from_its_folder(
    tiny_shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    experiment = tmp_path / "experiment"
    (experiment / "data").mkdir(parents=True)
    (experiment / "data" / "shards").symlink_to(tiny_shards)
    config = write(experiment / "configs" / "c.yaml", "data:\n  shards: [../data/shards]\n")
    monkeypatch.chdir(tmp_path)
    assert resolve_config(config).data.shards == (str(experiment / "configs" / ".." / "data" / "shards"),)
    # The command line's paths stay the current folder's.
    assert resolve_config(config, {"shards": ("experiment/data/shards",)}).data.shards == (
        str(tmp_path / "experiment" / "data" / "shards"),
    )


def test_a_missing_path_of_a_config_is_an_error_naming_the_config_and_where_it_was_looked_for(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    write(tmp_path / "configs" / "c.yaml", "init_from: model.pt\n")
    write(tmp_path / "model.pt", "")  # beside the current folder, not the config
    monkeypatch.chdir(tmp_path)
    assert train_error(["x", "--config", "configs/c.yaml", "--run", "run"], capsys) == (
        f"configs/c.yaml: init_from: model.pt is not there ({tmp_path / 'configs' / 'model.pt'}; a relative "
        "path in a config is read from the config's folder)"
    )


def test_a_build_configs_scene_list_is_read_from_its_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    write(tmp_path / "recipes" / "scenes.txt", "bedroom_0001\n")
    config = write(tmp_path / "recipes" / "r.json", json.dumps({"scenes": {"scenes": "scenes.txt"}}))
    monkeypatch.chdir(tmp_path)
    values = read_options_file(config, prep.BUILD_SECTIONS, section_fields(prep.BUILD_SECTIONS), ConfigFileError)
    assert values == {"scenes": tmp_path / "recipes" / "scenes.txt"}
    write(tmp_path / "recipes" / "r.json", json.dumps({"scenes": "lists.txt"}))
    assert prep_error(config, tmp_path, capsys).startswith(f"{config}: scenes: lists.txt is not there")


@pytest.mark.parametrize("depth", ["1e30", "1e-30", "100001", "0.00009"])
def test_an_initial_depth_the_network_cannot_start_from_is_refused(
    depth: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    message = train_error([str(tmp_path), "--initial-depth", depth, "--run", str(tmp_path / "run")], capsys)
    assert message.startswith("initial_depth must be in [0.0001, 100000] metres"), message
    assert message.endswith(f"got {float(depth)!r}")
    assert not (tmp_path / "run").exists()


def test_the_initial_depth_bounds_are_accepted_and_named_from_a_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert resolve_config(overrides={"initial_depth": 1e-4}).model.initial_depth == 1e-4
    assert resolve_config(overrides={"initial_depth": 1e5}).model.initial_depth == 1e5
    config = write(tmp_path / "c.yaml", "initial_depth: 1.0e+30\n")
    assert train_error(["--config", str(config)], capsys).startswith(f"{config}: initial_depth must be in")


def test_indoor_eval_takes_its_options_from_a_config_file_and_the_command_line_over_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "recipes" / "shards").mkdir(parents=True)
    config = write(tmp_path / "recipes" / "eval.yaml", "batch_size: 4\nsave_vis: 2\nbaselines_shards: [shards]\n")
    monkeypatch.chdir(tmp_path)
    args = eval_cli.build_parser().parse_args(["model.pt", "test.h5", "--config", str(config), "--batch-size", "8"])
    options = command_options(args, "eval", eval_cli.EvalOptions)
    assert (options.batch_size, options.save_vis, options.device) == (8, 2, "auto")
    assert options.baselines_shards == (tmp_path / "recipes" / "shards",)  # read from the file's folder


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("samples: 0\n", "samples: must be >= 1, got 0"),
        ("sample: 3\n", "unknown option(s) sample (did you mean samples?)"),
        ("force: yes please\n", "force must be true or false, got 'yes please'"),
    ],
)
def test_a_preview_config_mistake_is_one_line_naming_the_file(
    text: str, message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "preview.yaml", text)
    assert prep.main(["preview", str(tmp_path), "--config", str(config)]) == 1
    assert capsys.readouterr().err == f"indoor-prep preview: error: {config}: {message}\n"


def test_the_demos_config_file_is_checked_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = write(tmp_path / "demo.json", '{"steps": 0, "seed": 3}')
    assert demo.main([str(tmp_path / "out"), "--config", str(config)]) == 1
    assert capsys.readouterr().err == "demo: error: --steps must be >= 1, got 0\n"
    assert not (tmp_path / "out").exists()


def test_a_config_file_may_name_an_output_that_does_not_exist_yet(tiny_shards: Path, tmp_path: Path) -> None:
    settings = tmp_path / "preview.yaml"
    settings.write_text("out: preview.png\n")
    assert prep.main(["preview", str(tiny_shards), "--config", str(settings)]) == 0
    assert (tmp_path / "preview.png").is_file()
