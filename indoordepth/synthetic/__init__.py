"""A synthetic NYU Depth V2: ray-cast box rooms rendered through the Kinect's calibrated cameras.

`room` builds seeded rooms, `trajectory` hand-held camera paths, `raycast` the exact renderer and
`textures` its colours, `world` the raw-layout scenes and labeled set (`indoor-prep make-demo`),
`matfiles` the labeled set's .mat files.
"""

from indoordepth.synthetic.world import (
    DEFAULT_FRAMES,
    DEFAULT_SCENES,
    DEFAULT_SEED,
    DEFAULT_TEST_FRAMES,
    DEFAULT_TEST_SCENES,
    WorldSummary,
    ground_truth_pose,
    make_demo_world,
    make_scene,
    render_pinhole,
    render_raw_depth,
    render_raw_rgb,
)

__all__ = [
    "DEFAULT_FRAMES",
    "DEFAULT_SCENES",
    "DEFAULT_SEED",
    "DEFAULT_TEST_FRAMES",
    "DEFAULT_TEST_SCENES",
    "WorldSummary",
    "ground_truth_pose",
    "make_demo_world",
    "make_scene",
    "render_pinhole",
    "render_raw_depth",
    "render_raw_rgb",
]
