# Fine-tuning on footage from an exported model (`--init-from MODEL.pt`, docs/footage.md):
# configs/footage.yaml's recipe less its flat depth start, which --init-from replaces (the DepthNet
# starts from the model's): indoor-train SHARDS --init-from MODEL.pt --config configs/footage_finetune.yaml
# Build the shards as for footage.yaml (sources 4 frames away, every 2nd frame a target):
#   indoor-prep build-shards --source 7scenes ROOT SHARDS --stride 2 --source-offset 4
# Not measured as a recipe of its own: the options are footage.yaml's.
# CPU-sized batch and resolution.
image_width: 96
image_height: 64
batch_size: 8
# A higher rate with warm-up and cosine decay.
lr: 3.0e-4
lr_warmup_steps: 20
lr_schedule: cosine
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
