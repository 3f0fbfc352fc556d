# Table IV 'Baseline (PLNet + Res1)' = Table V 'Baseline2' = Table VI (1 loss, 1 block): one residual
# pose block, photometric loss on the last stage only (MonoIndoor), plain SSIM. AbsRel 0.132, δ1 0.831.
ssim_k: 1.0
residual_blocks: 1
stage_weights: [0.0, 1.0]
