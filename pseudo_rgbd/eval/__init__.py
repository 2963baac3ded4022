"""Evaluation: KITTI odometry (kitti-odom-eval), ATE/RPE (evo), depth metrics, depth consistency, plots."""

from .ate import associate, ate, rpe
from .depth_metrics import DepthMetricsAccumulator, compute_depth_metrics
from .kitti_odometry import KittiResult, evaluate_kitti, evaluate_kitti_dirs

__all__ = [
    "associate", "ate", "rpe",
    "DepthMetricsAccumulator", "compute_depth_metrics",
    "KittiResult", "evaluate_kitti", "evaluate_kitti_dirs",
]
