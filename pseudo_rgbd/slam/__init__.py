"""Pseudo-RGBD SLAM core: ORB-SLAM2-style RGB-D tracking and local mapping on GTSAM.

Entry point: :class:`pseudo_rgbd.slam.system.System`.
"""
