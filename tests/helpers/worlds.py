"""Synthetic worlds rendered and built into shards with depth."""

from __future__ import annotations

from pathlib import Path


def synthetic_world_shards(
    root: Path,
    *,
    preset: str,
    scenes: int,
    frames: int,
    seed: int,
    build_options: list[str],
    frame_step: int = 1,
    render_step: int = 1,
) -> Path:
    """Render a synthetic world into root/world (one labeled test image) and build root/shards with depth."""
    from indoordepth.cli.prep import main as prep
    from indoordepth.synthetic.world import make_demo_world

    make_demo_world(
        root / "world",
        scenes=scenes,
        frames=frames,
        seed=seed,
        test_scenes=1,
        test_frames=1,
        progress=False,
        preset=preset,
        frame_step=frame_step,
        render_step=render_step,
    )
    assert (
        prep(
            [
                "build-shards",
                str(root / "world" / "raw"),
                str(root / "shards"),
                "--with-depth",
                *build_options,
                "--no-progress",
            ]
        )
        == 0
    )
    return root / "shards"
