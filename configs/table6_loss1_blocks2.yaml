# Table VI (1 photometric loss, 2 residual blocks): loss on the last stage only, plain SSIM.
# AbsRel 0.132, Log10 0.056, RMS 0.514, δ1 0.833.
ssim_k: 1.0
residual_blocks: 2
stage_weights: [0.0, 0.0, 1.0]
