# IndoorDepth, the paper's model (Table I; Table IV last row): SSIM' with k = 5, two residual
# pose blocks with a photometric loss on each (β = 1). NYUv2: AbsRel 0.126, Log10 0.054, RMS 0.494,
# δ 0.845 / 0.965 / 0.991. These are also the TrainConfig defaults.
ssim_k: 5.0
residual_blocks: 2
stage_weights: [0.0, 1.0, 1.0]
pose_input_order: temporal  # frames enter the pose encoder in time order, as in the authors' code
