"""Place recognition (bag of binary words), loop verification (3D-3D RANSAC; an
essential-matrix + two-view BA fallback for learned depth), pose-graph loop
correction (GTSAM) and relocalisation (PnP RANSAC) for the Pseudo-RGBD SLAM.

Array-level building blocks: vocabulary, database, verification, pose_graph, relocalization;
map-level drivers: loop_closing.LoopCloser / Relocalizer.
"""

from .config import DEFAULT_VOCABULARY, LoopConfig
from .database import Candidate, ConsistencyChecker, KeyframeDatabase
from .loop_closing import LoopCloser, LoopEvent, Relocalizer
from .pose_graph import (PoseGraphEdge, PoseGraphParams, correct_points, essential_graph_edges, loop_correction,
                         merge_segments, optimize_pose_graph)
from .relocalization import RelocKeyframe, RelocParams, RelocResult, relocalize, relocalize_against
from .verification import KeyframeFeatures, RansacParams, VerifyParams, VerifyResult, ransac_rigid, verify_loop
from .vocabulary import BowVector, Vocabulary, l1_score, train_vocabulary

__all__ = [
    "DEFAULT_VOCABULARY", "LoopConfig", "LoopCloser", "LoopEvent", "Relocalizer",
    "BowVector", "Vocabulary", "l1_score", "train_vocabulary",
    "Candidate", "ConsistencyChecker", "KeyframeDatabase",
    "KeyframeFeatures", "RansacParams", "VerifyParams", "VerifyResult", "ransac_rigid", "verify_loop",
    "PoseGraphEdge", "PoseGraphParams", "correct_points", "essential_graph_edges", "loop_correction",
    "merge_segments", "optimize_pose_graph",
    "RelocKeyframe", "RelocParams", "RelocResult", "relocalize", "relocalize_against",
]
