"""The Pseudo-RGBD SLAM system: depth + initial pose per frame -> tracking -> local mapping; outputs.

Usage::

    sys = System(camera, cfg, depth_source=SensorDepth(), motion=MotionModel(...), observers=[...],
                 loop_cfg=LoopConfig(), loop_closing=True)
    result = sys.run(sequence)          # or: for fd in seq: sys.process(fd); result = sys.finish()

Observers (dense TSDF, Rerun, the pose journal) get ``on_frame(frame, T_wc, tracked_kps)`` after every frame,
``on_keyframe(kf)`` for every new keyframe (kf.image / kf.depth_map are set during the call), and
``on_finish(result)`` once; ``on_loop(event, slam_map)`` after each loop correction (seen on the
tracking thread at the next frame). ``on_result(result)`` (a callable, e.g. writing the trajectory) runs before
the observers' ``on_finish``, which may take long (mesh extraction) and can be interrupted.

Every keyframe goes into the loop closer's database (relocalisation needs it); ``loop_closing=False``
only disables loop detection / correction. A KeyboardInterrupt or an exception during ``run`` stops cleanly: the
result holds everything computed so far (``result.interrupted``) and the exception is re-raised with the result
attached (``exc.slam_result``). The first failure of local mapping, loop closing or an observer stops the run as a
RunError; every failure is listed in ``result.errors`` (one line each).
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..background import BackgroundWorker
from ..camera import Camera
from ..camera.camera import StereoCamera
from ..errors import RunError, error_line
from ..geometry.transforms import inv_T
from ..io.frame import FrameData, to_gray
from .ba_worker import BAWorker
from .config import SlamConfig
from .depth_source import DepthSource, NetDepth
from .frame import Frame, edge_masked_depth
from .keyframe import KeyFrame
from .local_mapping import LocalMapping
from .map import Map
from .motion_model import MotionModel, rigid
from .optimizer import optimize_pose
from .orb_extractor import OrbExtractor
from .tracking import Tracker
from .loop.config import LoopConfig

TIMING_KEYS = ("depth", "pose", "features", "tracking", "local_ba", "loop", "dense")


class SlamObserver:
    """Hooks for modules that consume SLAM output (no-ops by default); ``name`` is used in error messages."""

    name = "observer"

    def on_frame(self, frame: Frame, T_wc: np.ndarray, tracked_kps: np.ndarray) -> None: ...

    def on_keyframe(self, kf: KeyFrame) -> None: ...

    def on_finish(self, result: "SlamResult") -> None: ...

    def on_loop(self, event, slam_map: Map) -> None: ...


@dataclass
class FrameRecord:
    """Per input frame: source index, timestamp, reference keyframe and pose relative to it (ref_kf -1: before the
    map existed, T_ref_c is then T_wc), status (event: "reloc" = relocalised after a loss, "new_segment" = a new
    map segment started on it, "odometry" = tracked on the last frame's map and depth points where the local map
    had too few: made a keyframe when mapping (SlamConfig.odometry_keyframe), or past the saved map in localisation
    mode; else "")."""

    index: int
    timestamp: float
    ref_kf: int
    T_ref_c: np.ndarray
    tracked: bool
    n_inliers: int
    event: str = ""
    matches: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (point ids, uv px, octave) of its map inliers
    keyframe: bool = False  # the frame made its reference keyframe


def refine_frame_poses(records: list[FrameRecord], slam_map: Map, K: StereoCamera, cfg: SlamConfig) -> int:
    """Final poses of the frames against the final map: each tracked frame is re-optimised on the 2D
    reprojections of its map inliers that are still good points (a keyframe's frame: of the keyframe's points
    now), motion-only BA from its current pose; with at least cfg.min_inliers inliers its pose relative to its
    reference keyframe is replaced, else kept. A frame was tracked against the points as they were then, and a
    keyframe was last moved by the local BA that had it in its window; later BAs and loop corrections moved
    the points since. The keyframes themselves (the map, keyframes.tum) keep their BA poses.
    Returns the number of frames refined. Hold map.lock."""
    pts = slam_map.points
    inv_sigma2 = 1.0 / cfg.scale_factor ** (2 * np.arange(cfg.n_levels))
    n = 0
    for r in records:
        kf = slam_map.keyframes.get(r.ref_kf)
        if kf is None:
            continue
        if r.matches is not None:
            ids, uv, octv = r.matches
        elif r.keyframe and not kf.bad:  # a keyframe's own frame: its points now
            k = np.flatnonzero(kf.mp >= 0)
            ids, uv, octv = kf.mp[k], kf.uv[k], kf.octave[k]
        else:
            continue
        good = ~pts.bad[ids]
        if good.sum() < cfg.min_inliers:
            continue
        T_cw0 = inv_T(slam_map.frame_pose(r.ref_kf, r.T_ref_c))
        res = optimize_pose(K, T_cw0, pts.pos[ids[good]], uv[good].astype(np.float64), np.full(int(good.sum()), np.nan),
                            inv_sigma2[octv[good]], cfg.chi2_mono, cfg.chi2_stereo, cfg.pose_opt_rounds,
                            cfg.pose_opt_iters)
        if res.n_inliers >= cfg.min_inliers:
            r.T_ref_c = rigid(inv_T(slam_map.kf_pose(r.ref_kf)) @ inv_T(res.T_cw))
            n += 1
    return n


@dataclass
class SlamResult:
    """Everything a run produced. poses: (N,4,4) T_wc per processed frame (after local BA)."""

    stamps: np.ndarray
    indices: np.ndarray
    poses: np.ndarray
    tracked: np.ndarray
    lost_frames: list[int]
    keyframes: list[KeyFrame]
    kf_poses: np.ndarray
    points: np.ndarray
    colors: np.ndarray
    relocalizations: int
    loops: int
    wall_s: float
    timing_ms: dict
    n_input_frames: int
    interrupted: bool = False
    stats: dict = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)  # one line per failure (the first one stopped the run)
    frames_without_depth: list[int] = field(default_factory=list)  # source indices tracked without usable depth
    latency_ms: dict | None = None  # {median, p95, max, n}: frame read -> pose available (System.latencies)
    pose_jumps: list[int] = field(default_factory=list)  # source indices of frames that jump from the previous one


@dataclass
class _Prepared:
    fd: FrameData
    t_read: float
    image: np.ndarray
    depth: np.ndarray
    depth_kp: np.ndarray | None
    feats: object
    T_rel: np.ndarray | None
    t_depth: float
    t_pose: float
    t_feat: float
    net_input: object  # the image as the networks take it (OnnxModel.prepare), or the image (no network)


class _Raise:
    def __init__(self, e: BaseException):
        self.e = e


_END = object()


def _drain(q: "queue.Queue"):
    while True:
        item = q.get()
        if item is _END:
            return
        if isinstance(item, _Raise):
            raise item.e
        yield item


class System:
    """Drives depth, motion prediction, feature extraction, tracking and local mapping."""

    def __init__(self, camera: Camera, cfg: SlamConfig, depth_source: DepthSource,
                 motion: MotionModel | None = None, observers: list | None = None, total_frames: int | None = None,
                 loop_cfg: LoopConfig | None = None, loop_closing: bool = True):
        from .loop.loop_closing import LoopCloser, Relocalizer
        from .loop.vocabulary import Vocabulary

        self.cfg = cfg
        self.cam_in = camera
        tw = cfg.tracking_width if cfg.tracking_width and cfg.tracking_width < camera.width else camera.width
        th = int(round(camera.height * tw / camera.width)) if tw != camera.width else camera.height
        self.cam = camera.scaled(tw, th) if tw != camera.width else camera
        self.sx = tw / camera.width
        self.size = (tw, th)
        # bf is given at the native resolution; it scales with fx. Sensor depth may use its own bf.
        sensor = getattr(depth_source, "name", "") == "sensor"
        bf = cfg.sensor_bf if (sensor and cfg.sensor_bf > 0) else cfg.bf
        if sensor:  # metric sensor depth: its own trust in local BA, no rescaling, tracked poses kept
            cfg = cfg.replace(ba_depth_sigma=cfg.sensor_ba_depth_sigma, reloc_depth_rescale=False, depth_weight=False,
                              refine_frames=False, final_ba=False)
            self.cfg = cfg
        self.bf = bf * self.sx
        self.th_depth_m = cfg.th_depth * bf / camera.fx  # ThDepth * b: depth units
        self.K = StereoCamera(self.cam.undistorted(), self.bf)  # keypoints are undistorted into the same K
        self.depth = depth_source
        self.motion = motion or MotionModel("constant_velocity")
        # the network model whose input each frame is pre-processed for once (depth and pose networks of one
        # model share it; two different models each pre-process their own)
        nets = {id(m): m for m in (depth_source.model if isinstance(depth_source, NetDepth) else None,
                                   self.motion.model if self.motion.kind == "pose_net" else None) if m is not None}
        self._net_prepare = getattr(next(iter(nets.values())), "prepare", None) if len(nets) == 1 else None
        self.observers = list(observers or [])
        self.on_result = None  # f(SlamResult) before the observers' on_finish (the caller writes the trajectory)
        self.extractor = OrbExtractor.from_config(cfg)
        self._feat_pool = ThreadPoolExecutor(1, thread_name_prefix="slam-orb")  # ORB beside depth / pose inference
        self.map = Map(cfg.covis_min_shared)
        # the BA process: local mapping's BAs and the global BA solve there; closed last, in finish
        self.ba_process = BAWorker() if (cfg.local_mapping and cfg.ba_process) else None
        self.local_mapping = LocalMapping(cfg, self.map, self.K, ba_process=self.ba_process)
        lc = loop_cfg if loop_cfg is not None else LoopConfig()
        if not loop_closing and lc.loop_closing:
            lc = dataclasses.replace(lc, loop_closing=False)
        self.loop_cfg = lc
        self.closer = LoopCloser(Vocabulary.load(lc.vocabulary_path()), self.map, lc,
                                 threaded=cfg.local_mapping_thread)
        self.relocalizer = Relocalizer(self.closer)
        self.local_mapping.closer = self.closer
        # the global BA after a loop correction, in its own thread as ORB-SLAM2's (only the newest request runs:
        # a later loop makes an older one stale); inline with local mapping
        self.global_ba = BackgroundWorker("global-ba", self._global_ba, threaded=cfg.local_mapping_thread,
                                          latest_only=True)
        if lc.global_ba and cfg.local_mapping:
            self.closer.after_correction = lambda kf, epoch: self.global_ba.put((kf, epoch))
        self._n_loop_events = 0
        self.tracker = Tracker(cfg, self.K, tw, th, self.map, self.local_mapping, self.relocalizer,
                               lc.reloc_max_frames, lc.segment_min_points)
        self.records: list[FrameRecord] = []
        self.n_refined, self.refine_s = 0, 0.0  # frames re-optimised against the final map (cfg.refine_frames), seconds
        self.timing = {k: 0.0 for k in TIMING_KEYS}
        self.total_frames = total_frames
        self._prev_input = None  # the last processed frame's _Prepared.net_input (process())
        self._t0 = time.perf_counter()
        self._n = 0
        self._finished: SlamResult | None = None
        self.frames_without_depth: list[int] = []  # source indices whose depth was (nearly) all invalid
        self.latencies: list[float] = []  # per frame: seconds from read (FrameData.t_read) to pose and observers
        self.sessions: list = []  # map_io.SessionRecords of the sessions of a loaded map (load_map)
        if self.cam.has_distortion:
            self._maps = self.cam.undistort_maps()
        else:
            self._maps = None

    # -------------------------------------------------------------------------------- saved maps
    def load_map(self, saved, localize: bool = False) -> None:
        """Start in a saved map (map_io.SavedMap; before the first frame): its keyframes and points become this
        map, every good keyframe goes into the place-recognition database, and tracking starts lost, so the first
        frames are relocalised against it. New keyframes join it (a new session; a loop closure between the
        sessions corrects both), unless ``localize``: then frames are only tracked against it (no keyframes, no
        new segments; frames that cannot be relocalised stay lost). Observers with ``on_map_loaded`` see it."""
        if self.records:
            raise RuntimeError("load_map: call before the first frame")
        src = saved.map
        m = self.map
        with m.lock:
            for kf in src.keyframes.values():
                kf.camera = self.cam
            m.keyframes, m.points, m._next_kf = src.keyframes, src.points, src._next_kf
            good = sorted(m.good_keyframes(), key=lambda k: k.id)
        with self.closer.db.lock:
            for kf in good:
                self.closer.db.add(kf.id, self.closer.bow_of(kf)[0])
        self.closer.loop_edges = list(saved.loop_edges)
        self.sessions = list(saved.sessions)
        tr = self.tracker
        tr.localize = localize
        tr.session = len(self.sessions)
        if good:
            tr.ref_kf = good[-1]
            tr.segment = tr.ref_kf.segment
            tr.lost, tr.n_lost = True, 0
        for o in self.observers:
            if hasattr(o, "on_map_loaded"):
                o.on_map_loaded(m)

    def session_records(self, info: dict | None = None):
        """This run's frame records as a map_io.SessionRecords (``info``: the session's input, depth, model)."""
        from .map_io import SessionRecords

        r = self.records
        return SessionRecords(np.array([x.index for x in r], np.int64), np.array([x.timestamp for x in r]),
                              np.array([x.ref_kf for x in r], np.int64),
                              np.array([x.T_ref_c for x in r]).reshape(-1, 4, 4),
                              np.array([x.tracked for x in r], bool), dict(info or {}))

    def save_map(self, out_dir, info: dict, session_info: dict | None = None) -> dict:
        """Write the map with every session's records (the loaded ones and this run's) to out_dir
        (map_io.save_map; after finish, or with the threads stopped). Returns the manifest."""
        from .map_io import save_map

        with self.map.lock:
            return save_map(out_dir, self.map, self.cam, self.closer.loop_edges,
                            self.sessions + [self.session_records(session_info)], info)

    # -------------------------------------------------------------------------------- per frame
    def prepare(self, fd: FrameData, prev_input) -> "_Prepared":
        """Per-frame work that does not need the map: resize, depth, pose-net motion, ORB features (in a
        worker thread, beside the networks). prev_input: the previous frame's net_input (its image, or that
        pre-processed for the networks). Thread-safe with respect to tracking (run() does it frames ahead in
        a reader thread)."""
        t_read = fd.t_read if fd.t_read is not None else time.perf_counter()
        img = fd.image
        if img.shape[1] != self.size[0]:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        feat = self._feat_pool.submit(self._features, img)  # OpenCV and onnxruntime release the GIL: in parallel
        t = time.perf_counter()
        x = fd.image if self._net_prepare is None else self._net_prepare(fd.image)
        D = self._checked_depth(fd, self.depth(fd, self.size, x) if isinstance(self.depth, NetDepth)
                                else self.depth(fd, self.size))
        D_kp = edge_masked_depth(D, self.cfg.depth_edge_radius, self.cfg.depth_edge_ratio) if D is not None else None
        t_depth = time.perf_counter() - t
        t = time.perf_counter()
        T_rel = self.motion.relative_net(x, prev_input)
        t_pose = time.perf_counter() - t
        feats, t_feat = feat.result()
        return _Prepared(fd, t_read, img, D, D_kp, feats, T_rel, t_depth, t_pose, t_feat, x)

    def _checked_depth(self, fd: FrameData, D: np.ndarray | None) -> np.ndarray | None:
        """Depth with non-finite values set to 0 (invalid); a frame with less than depth_min_valid of its pixels
        valid is listed in frames_without_depth (it is tracked on its 2D matches, and adds no map points)."""
        if D is None:
            return None
        ok = np.isfinite(D) & (D >= self.cfg.min_depth)
        if not ok.all():
            D = np.where(ok, D, np.float32(0)).astype(np.float32, copy=False)
        if ok.mean() < self.cfg.depth_min_valid:
            self.frames_without_depth.append(int(fd.index))
        return D

    def _features(self, img: np.ndarray):
        """ORB features of the tracking-size image and the seconds they took."""
        t = time.perf_counter()
        gray = to_gray(img)
        return self.extractor.extract(gray, self.cam), time.perf_counter() - t

    def process(self, fd: FrameData) -> FrameRecord:
        """Track one input frame (prepare + track); returns its record."""
        prep = self.prepare(fd, self._prev_input)
        self._prev_input = prep.net_input
        return self.track(prep)

    def track(self, prep: "_Prepared") -> FrameRecord:
        """Track a prepared frame against the map; returns its record."""
        for name, err in self._worker_errors():
            raise RunError(f"{name} failed: {error_line(err)}") from err
        self._loop_events()
        cfg = self.cfg
        fd = prep.fd
        self.timing["depth"] += prep.t_depth
        self.timing["pose"] += prep.t_pose
        self.timing["features"] += prep.t_feat
        t = time.perf_counter()
        tr = self.tracker
        last = tr.last
        g = tr.depth_gain  # network depth -> map units (relocalisation rescaling; 1 otherwise)
        D, D_kp, T_rel = prep.depth, prep.depth_kp, prep.T_rel
        if g != 1.0:
            D = D * np.float32(g) if D is not None else None
            D_kp = D_kp * np.float32(g) if D_kp is not None else None
            if T_rel is not None:
                T_rel = T_rel.copy()
                T_rel[:3, 3] *= g
        f = Frame(self._n, fd.index, fd.timestamp, self.cam, prep.feats, D, self.bf, self.th_depth_m,
                  cfg.min_depth, prep.image, kp_depth_map=D_kp)
        # the whole frame sees one map: BA write-backs and loop corrections wait (ORB-SLAM2 mMutexMapUpdate)
        with self.map.update_lock:
            if last is not None:
                # the last frame's pose follows BA and loops through its reference keyframe (ORB-SLAM2 UpdateLastFrame)
                rec = self.records[-1]
                with self.map.lock:
                    last.T_wc = self.record_pose(rec)
                T_cv = self.motion.relative(None, None)  # constant velocity (identity with no velocity)
                # the pose network's prediction, checked against constant velocity: on video unlike its training
                # the network's motion can be wrong where the last frame's motion is not
                T_alt = rigid(last.T_wc @ T_cv) if (T_rel is not None and cfg.motion_check_cv != "never") else None
                T_pred = rigid(last.T_wc @ (T_rel if T_rel is not None else T_cv))
            else:
                T_pred = fd.pose_gt.copy() if (fd.pose_gt is not None and cfg.init_from_gt) else np.eye(4)
                T_alt = None
            res = tr.track(f, T_pred, T_alt)
            ref = tr.ref_kf
            T_ref_c = rigid(inv_T(ref.T_wc) @ f.T_wc) if ref is not None else f.T_wc.copy()
        if not res.tracked or last is None or not last.tracked:
            self.motion.reset()  # lost / just relocalised: no velocity to trust (ORB-SLAM2 clears it)
        else:
            self.motion.update(last.T_wc, f.T_wc)
        event = "reloc" if res.relocalized else ("new_segment" if res.reinitialised else
                                                 ("odometry" if res.odometry else ""))
        rec = FrameRecord(fd.index, fd.timestamp, ref.id if ref is not None else -1, T_ref_c, res.tracked,
                          res.n_inliers, event)
        rec.keyframe = ref is not None and ref.frame_id == f.id
        if cfg.refine_frames and res.tracked and ref is not None and not rec.keyframe:
            k = np.flatnonzero(f.mp >= 0)
            rec.matches = (f.mp[k].astype(np.int32), f.uv[k].astype(np.float32), f.octave[k].astype(np.int8))
        self.records.append(rec)
        self.timing["tracking"] += time.perf_counter() - t

        if self.observers:
            t = time.perf_counter()
            kps = f.uv[f.mp >= 0]
            for o in self.observers:
                try:
                    if res.new_keyframe is not None and hasattr(o, "on_keyframe"):
                        o.on_keyframe(res.new_keyframe)
                    if hasattr(o, "on_frame"):
                        o.on_frame(f, f.T_wc, kps)
                except Exception as e:  # the first failure stops the run (its outputs so far are written)
                    raise RunError(f"{_observer_name(o)} failed at frame {fd.index}: {error_line(e)}") from e
            self.timing["dense"] += time.perf_counter() - t
        if res.new_keyframe is not None:
            res.new_keyframe.image = None
            res.new_keyframe.depth_map = None
        f.image = None
        self._n += 1
        self.latencies.append(time.perf_counter() - prep.t_read)
        return rec

    # -------------------------------------------------------------------------------- run / finish
    def run(self, sequence, progress: bool = True, prefetch: int = 2, fresh: bool = False) -> SlamResult:
        """Process every frame of a sequence; reading, depth, pose net and features of the next frames
        run in a reader thread (``prefetch`` frames ahead; 0 = inline). ``fresh`` (live sources, which keep only
        their newest frame): the reader takes the next frame only once tracking has taken the prepared one, so no
        prepared frame grows old in the queue. On KeyboardInterrupt or an exception: finish with what exists,
        attach the result to the exception (``exc.slam_result``) and re-raise."""
        bar = None
        if progress:
            from tqdm import tqdm

            try:
                total = len(sequence)
            except TypeError:  # a live source
                total = None
            bar = tqdm(total=total, unit="frame", desc="slam", dynamic_ncols=True)
        stop = threading.Event()
        reader = None
        try:
            if prefetch > 0:
                q: queue.Queue = queue.Queue(maxsize=prefetch)
                reader = threading.Thread(target=self._reader, args=(sequence, q, stop, fresh), name="slam-reader",
                                          daemon=True)
                reader.start()
                items = _drain(q)
            else:
                items = self._inline(sequence)
            for prep in items:
                self.track(prep)
                if bar is not None:
                    bar.update(1)
                    if self._n % 10 == 0:
                        r = self.records[-1]
                        bar.set_postfix(kf=len(self.map.keyframes), inl=r.n_inliers,
                                        lost=sum(not x.tracked for x in self.records))
        except BaseException as e:
            stop.set()
            if bar is not None:
                bar.close()
                bar = None
            e.slam_result = self.finish(interrupted=True, error=e)  # type: ignore[attr-defined]
            raise
        finally:
            stop.set()
            if reader is not None:
                reader.join(timeout=10)
            if bar is not None:
                bar.close()
        return self.finish()

    def _inline(self, sequence):
        prev = None
        for fd in sequence:
            prep = self.prepare(fd, prev)
            prev = prep.net_input
            yield prep

    def _reader(self, sequence, q: "queue.Queue", stop: threading.Event, fresh: bool = False) -> None:
        def put(item) -> bool:
            while not stop.is_set():
                try:
                    q.put(item, timeout=0.05)
                    return True
                except queue.Full:
                    continue
            return False

        frames = iter(sequence)
        try:
            prev = None
            while True:
                while fresh and not q.empty() and not stop.is_set():  # the prepared frame is not taken yet
                    time.sleep(0.002)
                if stop.is_set():
                    return
                fd = next(frames, None)
                if fd is None:
                    break
                prep = self.prepare(fd, prev)
                if not put(prep):
                    return
                prev = prep.net_input
            put(_END)
        except BaseException as e:  # includes a KeyboardInterrupt raised by the reader
            put(_Raise(e))
        finally:
            close = getattr(frames, "close", None)
            if close is not None:  # a generator: its cleanup (a live source's reader thread) runs now
                close()

    def _loop_events(self) -> None:
        """Tell observers about loops corrected since the last call; the tracker follows merged segments."""
        evs = self.closer.events
        while self._n_loop_events < len(evs):
            ev = evs[self._n_loop_events]
            self._n_loop_events += 1
            if ev.merged_segments:
                self.tracker._adopt_segment()
            for o in self.observers:
                if hasattr(o, "on_loop"):
                    o.on_loop(ev, self.map)

    def record_pose(self, rec: FrameRecord) -> np.ndarray:
        """T_wc of a recorded frame: its reference keyframe's current pose times the relative pose (hold map.lock)."""
        return self.map.frame_pose(rec.ref_kf, rec.T_ref_c)

    def _global_ba(self, requests: list) -> None:
        kf, epoch = requests[-1]
        self.local_mapping.global_ba(kf, epoch)

    def _worker_errors(self) -> list[tuple[str, BaseException]]:
        workers = (("local mapping", self.local_mapping), ("loop closing", self.closer), ("global BA", self.global_ba))
        return [(n, w.error) for n, w in workers if w.error is not None]

    def finish(self, interrupted: bool = False, error: BaseException | None = None) -> SlamResult:
        """Stop local mapping and loop closing, collect the result, call on_result, then the observers'
        on_finish (idempotent). ``error``: the exception that stopped the run (listed in result.errors unless
        it is an interruption)."""
        if self._finished is not None:
            return self._finished
        if interrupted:
            self.local_mapping.abort()
            self.closer.abort()
            self.global_ba.abort()
        else:
            self.local_mapping.finish()
            self.closer.finish()
            self.global_ba.join()
        if not interrupted and self.cfg.final_ba and self.cfg.local_mapping and not self.tracker.localize:
            # one BA over the current segment (counted in stats global_ba_runs / global_ba_s); 7-Scenes with
            # models/7scenes, 6 runs alternating: ATE 0.039-0.043 m against 0.043-0.060 m without (docs/RESULTS.md)
            with self.map.lock:
                last = max((k for k in self.map.keyframes.values() if not k.bad
                            and k.segment == self.tracker.segment), key=lambda k: k.id, default=None)
            if last is not None:
                self.local_mapping.global_ba(last, self.closer.epoch)
        if self.ba_process is not None:  # last: nothing can use it any more (a later BA solves in this process)
            self.ba_process.close()
            self.ba_process = self.local_mapping.ba_process = None
        self._feat_pool.shutdown(wait=True)
        self._loop_events()
        self.timing["local_ba"] = self.local_mapping.ba_time_s
        self.timing["loop"] = self.closer.time_s
        wall = time.perf_counter() - self._t0
        m = self.map
        with m.lock:
            if self.cfg.refine_frames:
                t = time.perf_counter()
                self.n_refined = refine_frame_poses(self.records, m, self.K, self.cfg)
                self.refine_s = time.perf_counter() - t
            poses = np.stack([self.record_pose(r) for r in self.records]) if self.records \
                else np.zeros((0, 4, 4))
            # this session's keyframes (a loaded map's earlier ones belong to other inputs: map_io keeps them)
            kfs = sorted((k for k in m.good_keyframes() if k.session == self.tracker.session), key=lambda k: k.id)
            kf_poses = np.stack([k.T_wc for k in kfs]) if kfs else np.zeros((0, 4, 4))
            good = m.points.good_ids()
            pts = m.points.pos[good].copy()
            cols = m.points.color[good].copy()
        n = max(len(self.records), 1)
        timing_ms = {k: 1000.0 * v / n for k, v in self.timing.items()}
        res = SlamResult(
            stamps=np.array([r.timestamp for r in self.records], dtype=np.float64),
            indices=np.array([r.index for r in self.records], dtype=np.int64),
            poses=poses,
            tracked=np.array([r.tracked for r in self.records], dtype=bool),
            lost_frames=[r.index for r in self.records if not r.tracked],
            keyframes=kfs, kf_poses=kf_poses, points=pts, colors=cols,
            relocalizations=self.tracker.n_relocalized, loops=self.closer.n_loops, wall_s=wall, timing_ms=timing_ms,
            n_input_frames=self.total_frames if self.total_frames is not None else len(self.records),
            interrupted=interrupted,
            frames_without_depth=sorted(self.frames_without_depth),
            pose_jumps=[int(self.records[i].index) for i in pose_jumps(poses, self.cfg.jump_factor, self.cfg.jump_window)],
            latency_ms=_latency_summary(self.latencies),
            stats={"ba_runs": self.local_mapping.n_ba, "global_ba_runs": self.local_mapping.n_global_ba,
                   "global_ba_s": round(self.local_mapping.global_ba_s, 3), "kf_culled": self.local_mapping.n_kf_culled,
                   "points_culled": self.local_mapping.n_pt_culled,
                   "points_triangulated": self.local_mapping.n_triangulated, "frames_refined": self.n_refined,
                   "refine_s": round(self.refine_s, 3),
                   "segments": self.tracker.n_segments,
                   "cv_predictions": self.tracker.n_alt_predictions,
                   "relocalized_frames": [r.index for r in self.records if r.event == "reloc"],
                   "segment_starts": [r.index for r in self.records if r.event == "new_segment"],
                   "odometry_frames": [r.index for r in self.records if r.event == "odometry"],
                   "loop_events": [{"kf": e.kf_id, "candidate": e.cand_id, "inliers": e.n_inliers,
                                    "merged_segments": e.merged_segments, "keyframes": e.n_keyframes,
                                    "error_before": round(float(e.error_before), 6),
                                    "error_after": round(float(e.error_after), 6),
                                    "wall_s": round(float(e.wall_s), 3)} for e in self.closer.events],
                   "reloc_tries": self.relocalizer.n_tries,
                   "tracking_size": list(self.size), "bf": self.bf, "th_depth": self.th_depth_m,
                   "depth_gain": round(self.tracker.depth_gain, 6),
                   "depth_spread": _spread_summary(self.tracker.depth_spreads)},
        )
        self._finished = res
        errors = res.errors
        if error is not None and not isinstance(error, KeyboardInterrupt):
            errors.append(error_line(error))
        for name, err in self._worker_errors():  # also those raised after the last frame
            if error is None or error.__cause__ is not err:
                errors.append(f"{name} failed: {error_line(err)}")
        failed = None
        if self.on_result is not None:
            try:
                self.on_result(res)
            except Exception as e:  # e.g. a full disk: the observers still finish (and close their files)
                failed = e
        for o in self.observers:
            if hasattr(o, "on_finish"):
                try:
                    o.on_finish(res)
                except Exception as e:  # a viewer or map failure must not lose the trajectory
                    errors.append(f"{_observer_name(o)} failed at the end: {error_line(e)}")
        if failed is not None:
            raise failed
        return res


def _observer_name(o) -> str:
    return getattr(o, "name", None) or type(o).__name__


def pose_jumps(poses: np.ndarray, factor: float, window: int) -> list[int]:
    """Rows i of (N,4,4) poses whose step from row i-1 exceeds ``factor`` x the median step of the ``window``
    rows on each side (and factor x half the whole run's median step, so a camera at rest does not make every
    small step a jump): single-frame jumps of the estimate that the tracker did not flag."""
    if len(poses) < 3:
        return []
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)  # steps[i - 1]: row i-1 -> i
    floor = 0.5 * float(np.median(steps))
    out = []
    for k, s in enumerate(steps):
        lo, hi = max(0, k - window), min(len(steps), k + window + 1)
        around = np.r_[steps[lo:k], steps[k + 1:hi]]
        if len(around) and s > factor * max(float(np.median(around)), floor) and s > 0:
            out.append(k + 1)
    return out


def _latency_summary(latencies: list[float]) -> dict | None:
    """Median / p95 / max of the per-frame latency, milliseconds."""
    if not latencies:
        return None
    a = 1000.0 * np.asarray(latencies)
    return {"median": round(float(np.median(a)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "max": round(float(a.max()), 2), "n": len(a)}


def _spread_summary(spreads: list[float]) -> dict | None:
    """Median / p90 of the per-judgement depth disagreement with the map (log depth; Tracker._check_depth)."""
    if not spreads:
        return None
    a = np.asarray(spreads)
    return {"median": round(float(np.median(a)), 4), "p90": round(float(np.percentile(a, 90)), 4), "n": len(a)}
