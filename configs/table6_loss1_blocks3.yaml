# Table VI (1 photometric loss, 3 residual blocks), plain SSIM. AbsRel 0.133, Log10 0.057, RMS 0.519, δ1 0.827.
ssim_k: 1.0
residual_blocks: 3
stage_weights: [0.0, 0.0, 0.0, 1.0]
