"""Evaluation: the depth metrics, the NYUv2 and ScanNet protocols, and the evaluation runner."""

from indoordepth.evaluate.metrics import METRIC_NAMES, compute_depth_metrics, median_scale
from indoordepth.evaluate.protocols import PROTOCOLS, Protocol, get_protocol, protocol_for
from indoordepth.evaluate.runner import PAPER_INDOORDEPTH, EvalResult, evaluate
from indoordepth.evaluate.scoring import ImageRow, Predictor

__all__ = [
    "METRIC_NAMES",
    "PAPER_INDOORDEPTH",
    "PROTOCOLS",
    "EvalResult",
    "ImageRow",
    "Predictor",
    "Protocol",
    "compute_depth_metrics",
    "evaluate",
    "get_protocol",
    "median_scale",
    "protocol_for",
]
