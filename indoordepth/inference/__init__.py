"""Inference: a trained depth model's files, its input, its depth, and `indoor-predict`'s images in and depth files out.

Nothing here imports training; this file imports nothing, so that the torch-free modules (predict,
input_files, output_files, predict_onnx, onnx_format, resample, point_cloud) load without torch.
"""
