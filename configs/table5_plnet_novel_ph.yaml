# Table V 'Baseline1 + Novel-Ph': PLNet with SSIM' k = 5. AbsRel 0.147, Log10 0.063, RMS 0.554, δ1 0.801.
ssim_k: 5.0
residual_blocks: 0
stage_weights: [1.0]
