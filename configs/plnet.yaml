# PLNet (3 frames), Tables IV-VI first row: plain SSIM, no residual pose block.
# NYUv2: AbsRel 0.151, Log10 0.064, RMS 0.562, δ 0.790 / 0.953 / 0.989.
ssim_k: 1.0
residual_blocks: 0
stage_weights: [1.0]
