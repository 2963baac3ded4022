"""Adapters that feed SLAM output to the dense TSDF worker and the Rerun logger (SlamObserver hooks). The app
layer: slam/ knows nothing of dense/ and viz/; `run` (cli/cmd_run.py) wires them together here."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .slam.system import SlamObserver


class DenseObserver(SlamObserver):
    """Keyframes (colour, depth, T_wc at the tracking resolution) -> DenseWorker; final BA poses at the end.

    metres_per_unit: size of one depth unit in metres (network depth: the model's validation scale, so the
    voxel size and depth limits stay metric; sensor depth: 1). A failure of the dense worker is raised at the
    next keyframe (it stops the run) or by on_finish."""

    name = "dense map"

    def __init__(self, camera, out_dir: Path, cfg, metres_per_unit: float = 1.0):
        from .dense.worker import DenseWorker

        if metres_per_unit != 1.0:
            cfg = cfg.in_units(metres_per_unit)
        self.worker = DenseWorker(cfg, camera)
        self.out_dir = Path(out_dir)
        self.ids: set[int] = set()
        self.result = None

    def on_keyframe(self, kf) -> None:
        if kf.image is not None and kf.depth_map is not None:
            self.worker.add_keyframe(kf.id, kf.image, kf.depth_map, kf.T_wc)
            self.ids.add(kf.id)

    def on_finish(self, result) -> None:
        final = {kf.id: kf.T_wc for kf in result.keyframes if kf.id in self.ids}
        for k in self.ids - set(final):
            self.worker.remove_keyframe(k)
        if final:
            self.worker.update_poses(final)
        self.result = self.worker.finish(self.out_dir)


class RerunObserver(SlamObserver):
    """Frames (pose, image, depth, tracked keypoints) and, at the end, trajectory / keyframes / map points."""

    name = "rerun viewer"

    def __init__(self, mode: str, out_dir: Path, url: str | None, cfg=None):
        from .viz.rerun_logger import RerunLogger

        self.logger = RerunLogger(mode=mode, out_dir=out_dir, url=url, cfg=cfg)

    def on_frame(self, frame, T_wc, tracked_kps) -> None:
        self.logger.log_frame(frame.id, frame.timestamp, T_wc, frame.camera, frame.image, frame.depth_map,
                              tracked_kps, frame.tracked)

    def on_loop(self, event, slam_map) -> None:
        """A closed loop: its edge between the two keyframes (their corrected poses) joins the view's loop lines."""
        with slam_map.lock:
            T_a, T_b = slam_map.kf_pose(event.cand_id), slam_map.kf_pose(event.kf_id)
        self.logger.log_loop_edge(T_a, T_b)

    def on_map_loaded(self, slam_map) -> None:
        """A map loaded with --load-map: its keyframes and points are shown before the first frame."""
        with slam_map.lock:
            poses = [k.T_wc for k in slam_map.good_keyframes()]
            good = slam_map.points.good_ids()
            xyz, rgb = slam_map.points.pos[good].copy(), slam_map.points.color[good].copy()
        if poses:
            self.logger.log_keyframes(np.stack(poses), frame=0)
        if len(xyz):
            self.logger.log_map_points(xyz, rgb, frame=0)

    def on_finish(self, result) -> None:
        self.logger.log_trajectory(result.poses)
        self.logger.log_keyframes(result.kf_poses)
        if len(result.points):
            self.logger.log_map_points(result.points, result.colors)
        self.logger.close()


def make_observers(args, camera, out_dir: Path, dense_cfg, viz_cfg, metres_per_unit: float = 1.0) -> list:
    """Observers asked for on the command line (--no-dense, --rerun MODE) with the preset's dense / viz settings."""
    obs: list = []
    if not getattr(args, "no_dense", False):
        obs.append(DenseObserver(camera, out_dir, dense_cfg, metres_per_unit))
    mode = getattr(args, "rerun", "off")
    if mode and mode != "off":
        obs.append(RerunObserver(mode, out_dir, getattr(args, "rerun_url", None), viz_cfg))
    return obs
