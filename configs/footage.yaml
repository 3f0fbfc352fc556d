# Real footage on a 2-core CPU: the recipe for 7-Scenes-like handheld Kinect walks, measured on the
# redkitchen (frames 0-599 train, 600-699 test; docs/learning.md, "Real footage: the 7-Scenes
# kitchen"). Build the shards with the sources 4 frames from the target, every 2nd frame a target:
#   indoor-prep build-shards --source 7scenes ROOT SHARDS --with-depth --stride 2 --source-offset 4
#   indoor-train SHARDS --config configs/footage.yaml --max-steps 300
# (--with-depth only for the validation.) 300 steps: 0.67x the median-scaled constant's AbsRel on
# the test frames (0.210), log correlation 0.71, 0.52 of the Kinect-supervised DepthNet's gain over
# the constant, still above the layout prior (0.187). Without --max-steps it trains the
# paper's 30 epochs (1110 steps of the kitchen's 296 samples: 30-35 min at the demo's 1.6-1.8 s a
# step on 2 idle cores).
# It is configs/demo.yaml's recipe with a 2 m depth start and one more deviation from the paper's
# defaults, the pose network's rotation scale (the last option).
# CPU-sized batch and resolution.
image_width: 96
image_height: 64
batch_size: 8
# A higher rate with warm-up and cosine decay.
lr: 3.0e-4
lr_warmup_steps: 20
lr_schedule: cosine
# The DepthNet starts from a near-flat depth of 2 m at the image centre (the demo's 5 m; the
# kitchen's Kinect depth has a median of 1.9 m): at 300 steps 0.210 test AbsRel against 0.225 from
# 5 m, log correlation 0.71 against 0.64, the pose's rotation error 0.82 deg against 0.85 deg.
initial_depth: 2.0
# Every pose stage weighted, composed rather than re-warped.
stage_weights: [1.0, 1.0, 1.0]
pose_chain: compose
# The pose network on half-resolution pairs, flip-equivariant, with a translation output that
# reaches the scene's step in tens of updates and a faster rate of its own.
pose_input_downsample: 2
pose_unflip: true
pose_translation_scale: 0.1
pose_lr: 1.0e-3
# The kitchen turns 1.33 deg between a target and a source 4 frames away (median; p10-p90
# 0.62-2.66 deg; 2.96 deg at the paper's 10 frames). At the paper's rotation scale 0.01
# (Monodepth2's) the pose network alone, through the Kinect depth, predicts none of it in 60 steps
# (error 1.15 deg for a true 1.15 deg on the first 64 samples; translation cosine 0.49); at 0.05 it
# finds part of it (error 0.91 deg) and the step's direction (cosine 0.78). At 10 frames neither
# scale finds the motion in 60 steps (cosine 0.26-0.70, rotation error 0.88-0.99 of the true).
pose_rotation_scale: 0.05
