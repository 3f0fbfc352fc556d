# Table VI (3 photometric losses, 3 residual blocks), plain SSIM. AbsRel 0.131, Log10 0.056, RMS 0.510, δ1 0.835.
ssim_k: 1.0
residual_blocks: 3
stage_weights: [0.0, 1.0, 1.0, 1.0]
