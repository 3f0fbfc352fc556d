# Table IV 'Baseline + Novel-Ph' = Table V 'Baseline2 + Novel-Ph': one residual block, SSIM' k = 5.
# AbsRel 0.129, Log10 0.055, RMS 0.506, δ1 0.838.
ssim_k: 5.0
residual_blocks: 1
stage_weights: [0.0, 1.0]
