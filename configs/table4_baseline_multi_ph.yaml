# Table IV 'Baseline + Multi-Ph' = Table VI (2 losses, 2 blocks): two residual blocks, a photometric
# loss on each, plain SSIM. AbsRel 0.128, Log10 0.055, RMS 0.503, δ1 0.840.
ssim_k: 1.0
residual_blocks: 2
stage_weights: [0.0, 1.0, 1.0]
