"""The writers' one rule for an output file that exists (README, "Replacing files"): the same content is
written again, other content is refused in one line naming the file unless --force, which says so."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from helpers.authors_files import authors_weights, load_golden, write_authors_folder
from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.testsets import make_nyu_testset
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.provenance import sha256_file
from indoordepth.run.checkpoint import TRAINING_FORMAT


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def test_build_testset_refuses_to_replace_a_test_set_of_other_content_unless_force(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = make_nyu_testset(tmp_path, count=3, test=(1, 2))[0]
    argv = [
        "build-testset",
        "nyu",
        "--labeled",
        str(tmp_path / "labeled.mat"),
        "--splits",
        str(tmp_path / "splits.mat"),
        str(out),
        "--no-progress",
    ]
    built = sha256_file(out)
    assert prep_cli(argv) == 0  # the same command again: the same bytes
    assert sha256_file(out) == built
    capsys.readouterr()
    assert prep_cli([*argv, "--compression", "gzip"]) == 1
    err = one_line(capsys, "indoor-prep build-testset")
    assert err.startswith(f"{out}: already exists with other content (sha256 {built[:12]}…, this one ")
    assert err.endswith("give --force to replace it, or write to another file")
    assert sha256_file(out) == built and sorted(p.name for p in tmp_path.iterdir()) == [
        "labeled.mat",
        "nyu_test.h5",
        "nyu_test.json",
        "splits.mat",
    ]  # no temporary left
    assert prep_cli([*argv, "--compression", "gzip", "--force"]) == 0
    assert f"replacing {out}, a test set of other content (--force)" in capsys.readouterr().out
    assert sha256_file(out) != built


@pytest.mark.slow
def test_export_refuses_to_replace_a_file_of_other_content_unless_force(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    first = write_checkpoint(tmp_path / "a.pt", random_depth_net(0), fmt=TRAINING_FORMAT, step=3)
    second = write_checkpoint(tmp_path / "b.pt", random_depth_net(1), fmt=TRAINING_FORMAT, step=3)
    out = tmp_path / "model.pt"
    assert train_cli(["export", str(first), str(out)]) == 0
    exported = sha256_file(out)
    assert train_cli(["export", str(first), str(out)]) == 0 and sha256_file(out) == exported
    capsys.readouterr()
    assert train_cli(["export", str(second), str(out)]) == 1
    assert one_line(capsys, "indoor-train export").startswith(f"{out}: already exists with other content (sha256 ")
    assert sha256_file(out) == exported
    assert train_cli(["export", str(second), str(out), "--force"]) == 0
    assert f"replacing {out}, which held other content (--force)" in capsys.readouterr().out
    torch.testing.assert_close(torch.load(out, weights_only=True)["depth_net"], random_depth_net(1).state_dict())


@pytest.mark.slow
def test_import_authors_refuses_to_replace_a_file_of_other_content_unless_force(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = write_authors_folder(authors_weights(load_golden()), tmp_path / "weights_29", dtype=torch.float32)
    out = write_checkpoint(tmp_path / "model.pt", random_depth_net())  # someone's export
    theirs = sha256_file(out)
    assert train_cli(["import-authors", str(folder), str(out)]) == 1
    assert one_line(capsys, "indoor-train import-authors").startswith(f"{out}: already exists with other content")
    assert sha256_file(out) == theirs
    assert train_cli(["import-authors", str(folder), str(out), "--force"]) == 0
    assert sha256_file(out) != theirs
    assert train_cli(["import-authors", str(folder), str(out)]) == 0  # the same import again
