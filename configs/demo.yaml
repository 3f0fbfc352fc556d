# The demo's recipe (`make demo`, `python -m indoordepth.demo`): the options where it deviates from
# the paper's defaults, sized for a 2-core CPU and measured in docs/learning.md. Also a preset for
# `indoor-train SHARDS --config configs/demo.yaml` on the demo's shards.
# CPU-sized batch and resolution.
image_width: 96
image_height: 64
batch_size: 8
# A higher rate with warm-up and cosine decay.
lr: 3.0e-4
lr_warmup_steps: 20
lr_schedule: cosine
# Every seed's DepthNet starts from the same near-flat depth (5 m at the image centre), so that no
# seed starts with a depth ten times too far, where rotation explains the parallax.
initial_depth: 5.0
# Every pose stage weighted, composed rather than re-warped.
stage_weights: [1.0, 1.0, 1.0]
pose_chain: compose
# The pose network on half-resolution pairs, flip-equivariant, with a translation output that
# reaches the scene's step in tens of updates and a faster rate of its own.
pose_input_downsample: 2
pose_unflip: true
pose_translation_scale: 0.1
pose_lr: 1.0e-3
