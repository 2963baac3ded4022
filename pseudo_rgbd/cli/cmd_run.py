"""`pseudo-rgbd run`: Pseudo-RGBD SLAM on a sequence -> trajectory, keyframes, sparse map, run.json."""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

from ..api import default_model_dir, depth_and_motion
from ..camera import Camera
from ..errors import ConfigError, ModelError
from ..paths import PRESETS, model_source_hint, resolve_model_dir


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "run", help="run the Pseudo-RGBD SLAM on a video / image folder / dataset sequence",
        description="Track a sequence with ORB features + predicted (or sensor) depth, ORB-SLAM2 style on GTSAM. "
                    "Writes trajectory.tum, trajectory.kitti, keyframes.tum, map_points.ply and run.json to --out "
                    "(docs/OUTPUTS.md); while it runs, OUT/trajectory.partial.tum holds every tracked frame.",
    )
    p.add_argument("input", help="video file, image folder, TUM RGB-D folder, KITTI sequence folder, 7-Scenes folder, "
                                 "or live: a camera (0, /dev/video0) or a stream URL (rtsp://, http:// MJPEG) with "
                                 "--calib")
    p.add_argument("--calib", default=None, help="calibration file (default: the sequence's own; "
                                                  "`pseudo-rgbd calibrate` makes one from a chessboard video)")
    p.add_argument("--fov", type=float, default=None, metavar="DEG",
                   help="no calibration at all: guess it from the horizontal field of view (square pixels, centred "
                        "principal point, no distortion); a warning says so")
    p.add_argument("--model", default=None, help="model folder models/NAME (default: models/kitti for KITTI "
                                                  "sequences, models/7scenes for 7-Scenes folders, models/general "
                                                  "for everything else)")
    p.add_argument("--depth", choices=("net", "sensor"), default="net",
                   help="depth source: the depth network (pseudo-RGBD, default) or the sequence's depth maps")
    p.add_argument("--out", default="out/run", help="output folder (default out/run)")
    p.add_argument("--frames", default=None, metavar="A:B:C", help="frame selection START:STOP:STEP")
    p.add_argument("--preset", choices=("auto", *PRESETS), default="auto",
                   help="settings (configs/presets/NAME.yaml): indoor (dense map to 4 m), driving (dense map to 30 m) "
                        "or synthetic (the demo's, for models/synthetic); auto (default, printed): driving for KITTI "
                        "sequences and images wider than 2.5:1, else indoor, so a 16:9 dashcam video needs "
                        "--preset driving")
    p.add_argument("--config", default=None, metavar="YAML",
                   help="your own preset file instead of --preset: sections slam, loop, dense, viz, optionally "
                        "'base: indoor' to start from a shipped preset (docs/CONFIG.md)")
    p.add_argument("--motion", choices=("pose_net", "constant_velocity"), default=None,
                   help="initial pose of each frame (default: from the config; with --depth sensor "
                        "constant_velocity, since the pose network's translation is not metric)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="SECTION.KEY=VALUE",
                   help="setting overrides, e.g. --set slam.n_features=1500 loop.min_score_hops=1 dense.voxel_size=0.05 "
                        "(every key: docs/CONFIG.md); a key without its section is read from the one section that "
                        "has it")
    p.add_argument("--no-loop", action="store_true", help="disable loop detection / correction (relocalisation stays on)")
    p.add_argument("--no-dense", action="store_true", help="disable the dense TSDF map (mesh.ply, dense_points.ply)")
    p.add_argument("--rerun", choices=("off", "save", "spawn", "serve", "connect"), default="save",
                   help="Rerun visualisation: save -> OUT/recording.rrd (default), spawn a viewer, serve a "
                        "web viewer on localhost, connect to --rerun-url, or off")
    p.add_argument("--rerun-url", default=None, help="viewer URL for --rerun connect")
    p.add_argument("--adapt", type=float, default=0.0, metavar="MINUTES",
                   help="test-time adaptation: first fine-tune the model on INPUT itself (self-supervised, no labels) "
                        "within MINUTES (reading the frames, training and the export), write it to "
                        "OUT/adapted_model and track with it; a second run with the same input, model and budget "
                        "reuses it (default 0 = off)")
    p.add_argument("--deterministic", action="store_true",
                   help="the same trajectory bit for bit on every run: local mapping and loop closing run inline at "
                        "fixed points (slower; default: in their threads, where runs differ a little)")
    p.add_argument("--realtime", action="store_true",
                   help="play a file at its own frame rate and drop the frames tracking cannot keep up with, as a live "
                        "source always does (default: every frame, however long it takes)")
    p.add_argument("--pose-out", default=None, metavar="PATH|-",
                   help="also write each frame's pose as a TUM line the moment it is known, flushed per line: a file, "
                        "a FIFO, or - for stdout (the end-of-run summary then goes to stderr)")
    p.add_argument("--save-map", default=None, metavar="DIR",
                   help="write the map (keyframes, map points, covisibility, loop edges, every session's frame "
                        "records) to DIR at the end, also after Ctrl-C (docs/OUTPUTS.md, 'Saved maps')")
    p.add_argument("--load-map", default=None, metavar="DIR",
                   help="start in a map saved with --save-map: the first frames are relocalised against it and new "
                        "keyframes join it (multi-session). Refused when the camera or the vocabulary differ")
    p.add_argument("--localize", action="store_true",
                   help="with --load-map: only track against the saved map (no new keyframes or map points); where "
                        "it has too few points, tracking goes on from the previous frame's depth (odometry) and "
                        "relocalises as soon as it can")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _stop_on_signals(stopped: threading.Event) -> dict:
    """Ctrl-C (SIGINT) and SIGTERM (kill, timeout, a job scheduler) stop the run, so the outputs so far are
    written. The handler also sets ``stopped``: a KeyboardInterrupt raised while Python runs a finaliser
    (``__del__``) or a cleanup is swallowed, and _Stoppable raises it again at the next frame (a Ctrl-C to the
    process group was lost that way now and then, and the run went on to the end). Returns the previous handlers
    ({} off the main thread, where signals cannot be set)."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum, frame):
        stopped.set()
        raise KeyboardInterrupt(f"signal {signum}")

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


class _Stoppable:
    """A sequence that raises KeyboardInterrupt at its next frame once ``stopped`` is set (read in System.run)."""

    def __init__(self, seq, stopped: threading.Event):
        self.seq, self.stopped = seq, stopped

    def __len__(self) -> int:
        return len(self.seq)

    def __iter__(self):
        for fd in self.seq:
            if self.stopped.is_set():
                raise KeyboardInterrupt("signal")
            yield fd


def _ground_truth(gt_poses, res, indices=None):
    """Trajectory of the ground-truth poses of the processed frames, without the frames that have none; None
    without ground truth. gt_poses[k] belongs to the k-th selected frame, whose source index is indices[k]
    (frames skipped as unreadable or dropped are matched by index; without indices: the first frames)."""
    import numpy as np

    from ..io.trajectory import Trajectory

    if gt_poses is None:
        return None
    if indices is not None:
        pos = {int(s): k for k, s in enumerate(indices)}
        sel = [pos.get(int(i), len(gt_poses)) for i in res.indices]
    else:
        sel = list(range(len(res.poses)))
    if any(k >= len(gt_poses) for k in sel):
        return None
    g = np.asarray(gt_poses)[np.asarray(sel, dtype=np.int64)].reshape(-1, 4, 4)
    ok = np.isfinite(g).all(axis=(1, 2))
    return Trajectory(res.stamps[ok], g[ok])


def run(args) -> int:
    from ..io.live import RealtimeSequence
    from ..slam.run_outputs import JOURNAL_NAME, PoseJournal, write_outputs
    from ..observers import make_observers
    from ..procs import exit_with_parent_from_env
    from ..slam.system import System

    exit_with_parent_from_env()  # a run started by another run (run --adapt's SLAM pass) does not outlive it
    if args.rerun_url and args.rerun != "connect":
        raise ConfigError(f"--rerun-url {args.rerun_url}: only used with --rerun connect (got --rerun {args.rerun})")
    seq, live = _open_input(args)
    st = _configs(args, seq, live)
    cfg, loop_cfg = st.slam, st.loop
    out = Path(args.out)
    model, model_dir, adapt_info = _model(args, seq, cfg, out)
    depth, motion = _depth_and_motion(args, cfg, model, model_dir)
    out.mkdir(parents=True, exist_ok=True)
    indices = None if live else getattr(seq, "indices", None)  # each selected frame's source index (ground truth)
    if args.depth == "net":
        seq.read_depth = False  # the sequence's own depth maps are not used: not decoded
    if args.realtime and not live:
        seq = RealtimeSequence(seq)
    system = System(seq.camera, cfg, depth, motion, total_frames=None if live else len(seq), loop_cfg=loop_cfg,
                    loop_closing=not args.no_loop)
    system.observers.append(PoseJournal(out / JOURNAL_NAME))  # a kill -9 leaves every tracked frame
    if args.pose_out:
        system.observers.append(PoseJournal(sys.stdout if args.pose_out == "-" else Path(args.pose_out)))
    unit = _metres_per_unit(args, cfg, model, adapt_info)
    system.observers.extend(make_observers(args, system.cam, out, st.dense, st.viz, unit))
    saved, map_info = _start_map(args, system, loop_cfg, model, model_dir)
    gt_poses = seq.gt_poses() if hasattr(seq, "gt_poses") else None
    extra = {"input": str(args.input), "frame_selection": args.frames, "calib": args.calib,
             "camera": seq.camera.to_dict(), "preset": st.preset, "depth": args.depth,
             "model": str(model_dir) if model is not None else None, "motion_model": motion.kind,
             "loop_closing": not args.no_loop, "config": st.replace(slam=system.cfg).to_dict(),
             "adapt": adapt_info,
             "live": live, "realtime": bool(args.realtime or live),
             # filled while the sequence is read
             "unreadable_frames": getattr(seq, "unreadable", []), "dropped_frames": getattr(seq, "dropped", []),
             "map": {"loaded": args.load_map, "saved": args.save_map, "localize": bool(args.localize),
                     "session": len(saved.sessions) if saved is not None else 0}}
    session = {"input": str(args.input), "frames": args.frames, "calib": args.calib, "depth": args.depth,
               "model": extra["model"], "localize": bool(args.localize), "date": time.strftime("%Y-%m-%dT%H:%M:%S")}

    # the trajectory, map points and run.json are written as soon as the result exists, before the dense map and
    # the viewer finish (a second Ctrl-C or a kill during mesh extraction keeps them); run.json again after them
    def on_result(r):
        write_outputs(r, out, extra, gt=_ground_truth(gt_poses, r, indices))
        if args.save_map:
            system.save_map(args.save_map, map_info, session)

    system.on_result = on_result
    return _execute(args, system, seq, out, extra)


def _open_input(args):
    """(sequence, live) of args.input, with a camera: its own, --calib's or one guessed from --fov."""
    from ..io.live import LiveSequence, is_live_source
    from ..io.sequences import open_sequence

    live = is_live_source(args.input)
    if live:
        refused = (("--frames", args.frames), ("--adapt", args.adapt), ("--depth sensor", args.depth == "sensor"))
        for flag, bad in refused:
            if bad:
                raise ConfigError(f"{args.input}: {flag} needs a file or folder (a live camera or stream has no "
                                  "frame list to select from, adapt on, or sensor depth)")
        seq = LiveSequence(args.input, args.calib)
    else:
        seq = open_sequence(args.input, args.frames, args.calib)
    if args.fov is not None and not 10 <= args.fov <= 170:
        raise ConfigError(f"--fov {args.fov:g}: expected a horizontal field of view in degrees (10-170)")
    if seq.camera is None:
        if args.fov is None:
            raise ConfigError(f"{args.input}: no calibration found; pass --calib CAM.yaml or --fov DEG")
        w, h = seq.size if hasattr(seq, "size") else seq[0].image.shape[1::-1]
        seq.camera = Camera.from_fov(w, h, args.fov)
        print(f"warning: no calibration: guessed from --fov {args.fov:g} (fx = fy = {seq.camera.fx:.1f} px, "
              "centred); run `pseudo-rgbd calibrate` for an accurate one", file=sys.stderr)
    elif args.fov is not None:
        own = "--calib" if args.calib else "its own"
        raise ConfigError(f"--fov {args.fov:g}: {args.input} has a calibration ({own}); --fov is for inputs without one")
    return seq, live


def _configs(args, seq, live: bool):
    """The run's Settings after --preset (auto: printed), --config, --set, --deterministic, --motion; the flags that
    need no model are checked here too."""
    from ..settings import auto_preset, load_settings

    if args.config and args.preset != "auto":
        raise ConfigError(f"--config {args.config} and --preset {args.preset}: pass one (a preset file may say "
                          f"'base: {args.preset}')")
    preset = Path(args.config) if args.config else args.preset
    if preset == "auto":
        preset, why = auto_preset(seq, seq.camera)
        print(f"[run] preset {preset} ({why})", file=sys.stderr)
    st = load_settings(preset, args.set)
    cfg = st.slam
    if args.deterministic:
        if args.realtime or live:
            raise ConfigError("--deterministic: frames dropped by --realtime or a live source differ between runs")
        from ..slam.config import deterministic

        cfg = deterministic(cfg)
    if args.motion:
        cfg = cfg.replace(motion_model=args.motion)
    elif args.depth == "sensor" and cfg.motion_model == "pose_net":
        cfg = cfg.replace(motion_model="constant_velocity")  # metric depth + network-unit pose translation
    if not (args.adapt == 0 or (args.adapt > 0 and math.isfinite(args.adapt))):
        raise ConfigError(f"--adapt {args.adapt:g}: expected a training budget in minutes (> 0, or 0 = off)")
    if args.adapt and args.depth != "net":
        raise ConfigError("--adapt: adapts the depth network; it needs --depth net (got --depth sensor)")
    if args.localize and not args.load_map:
        raise ConfigError("--localize: tracks against a saved map; pass --load-map DIR")
    if args.load_map:
        from ..slam.map_io import read_manifest

        read_manifest(args.load_map)  # a wrong folder fails before any work
    return st.replace(slam=cfg)


def _model(args, seq, cfg, out: Path):
    """(OnnxModel or None, model folder, adapt info or None): --model or the input's default, adapted first with
    --adapt; a sequence without depth maps is refused for --depth sensor."""
    model = None
    model_dir = resolve_model_dir(args.model) if args.model else default_model_dir(seq)
    adapt_info = None
    if args.adapt:
        from ..learning.adapt import adapt_cached

        out.mkdir(parents=True, exist_ok=True)
        print(f"[adapt] adapting {model_dir} to {args.input} within {args.adapt:g} min", file=sys.stderr)
        try:
            init = model_dir

            def slam_pass(work: Path, minutes: float):
                from .slam_pass import SHARE, run_flags, sparse_targets

                return sparse_targets(args.input, init, work, SHARE * minutes * 60.0, run_flags(args))

            model_dir, adapt_info = adapt_cached(args.input, model_dir, out / "adapted_model", args.adapt,
                                                 calib=args.calib, frames=args.frames, slam_pass=slam_pass)
        except ModelError as e:
            raise ModelError(f"--adapt: model {model_dir}: {e}") from None
        print(f"[adapt] {'reused' if adapt_info['reused'] else 'wrote'} {model_dir} "
              f"({adapt_info['iterations']} iterations, depth units x {adapt_info.get('depth_unit_scale', 1.0):.4g})",
              file=sys.stderr)
    need_model = args.depth == "net" or cfg.motion_model == "pose_net"
    if need_model:
        if (model_dir / "model.json").is_file() or args.depth == "net":
            from ..learning.onnx_model import load_model

            try:
                model = load_model(model_dir)
            except ModelError as e:
                if not model_dir.is_dir():  # say where the models are looked for and how to point elsewhere
                    raise ModelError(f"{e}; {model_source_hint()}; or use --depth sensor") from None
                raise ModelError(f"{e}; pass --model models/NAME or --depth sensor") from None
    if args.depth == "sensor":
        has_depth = seq.has_depth() if hasattr(seq, "has_depth") else (len(seq) and seq[0].depth is not None)
        if not has_depth:
            from ..errors import SequenceError

            raise SequenceError(f"{args.input}: --depth sensor needs a sequence with depth maps (this one has none); "
                                "use --depth net")
    return model, model_dir, adapt_info


def _depth_and_motion(args, cfg, model, model_dir: Path):
    """(DepthSource, MotionModel); --motion pose_net without a pose network is an error, a default one a warning."""
    depth, motion = depth_and_motion(cfg, model, args.depth)
    if args.motion == "pose_net" and motion.kind != "pose_net":
        why = "has no pose network (pose.onnx)" if model is not None else "has no model (model.json not found)"
        raise ModelError(f"--motion pose_net: model folder {model_dir} {why}; use --motion constant_velocity or "
                         "--model with a pose network")
    if cfg.motion_model == "pose_net" and motion.kind != "pose_net" and model is not None:
        print(f"warning: model folder {model_dir} has no pose network (pose.onnx): each frame starts from "
              "constant-velocity motion", file=sys.stderr)
    return depth, motion


def _metres_per_unit(args, cfg, model, adapt_info) -> float:
    """Metres per map unit for the dense map: 1 for sensor depth; for network depth the median GT/prediction scale
    measured at export (if any); an adapted model (no depth labels on the input) keeps the scale of the model it
    was adapted from, as nearly as known."""
    if args.depth != "net":
        return 1.0
    scale = (model.meta.get("metrics") or {}).get("scale")
    if scale is None and adapt_info is not None:
        init_meta = Path(adapt_info["init"]) / "model.json"
        if init_meta.is_file():
            scale = (json.loads(init_meta.read_text()).get("metrics") or {}).get("scale")
    return float(scale or 1.0) / max(cfg.depth_scale, 1e-12)


def _start_map(args, system, loop_cfg, model, model_dir: Path):
    """(the loaded SavedMap or None, the map identity or None): --load-map puts the saved map into the system."""
    if not (args.load_map or args.save_map):
        return None, None
    from ..slam.map_io import load_compatible, map_identity

    map_info = map_identity(loop_cfg.vocabulary_path(), system.cfg, args.depth, model, model_dir)
    if not args.load_map:
        return None, map_info
    saved, warnings = load_compatible(args.load_map, system.cam, map_info)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    system.load_map(saved, localize=args.localize)
    print(f"[map] loaded {args.load_map}: {saved.manifest['keyframes']} keyframes, "
          f"{saved.manifest['map_points']} map points, {len(saved.sessions)} session(s)"
          + ("; localisation only" if args.localize else ""), file=sys.stderr)
    return saved, map_info


def _execute(args, system, seq, out: Path, extra: dict) -> int:
    """Run the SLAM with Ctrl-C / SIGTERM stopping it cleanly; print the summary; the exit code."""
    from ..slam.run_outputs import timing_table, write_run_json

    report = sys.stderr if args.pose_out == "-" else sys.stdout  # stdout carries the poses with --pose-out -
    stopped = threading.Event()
    old_handlers = _stop_on_signals(stopped)
    try:
        res = system.run(_Stoppable(seq, stopped), progress=not args.no_progress,
                         prefetch=1 if extra["realtime"] else 2, fresh=extra["realtime"])
        if stopped.is_set():  # the signal came after the last frame was read, and its exception was swallowed
            e = KeyboardInterrupt("signal")
            e.slam_result = res  # type: ignore[attr-defined]
            raise e
    except BaseException as e:
        res = getattr(e, "slam_result", None)
        if res is not None:
            s = write_run_json(res, out, extra)
            print(f"\nstopped after {s['frames']} frames; outputs so far written to {out}", file=sys.stderr)
            print(timing_table(s), file=sys.stderr)
            _report_errors(res, skip_first=not isinstance(e, KeyboardInterrupt))
        raise
    finally:
        for sig, old in old_handlers.items():
            if old is not None:
                signal.signal(sig, old)
    s = write_run_json(res, out, extra)
    print(timing_table(s), file=report)
    print(f"outputs written to {out}", file=report)
    return 1 if _report_errors(res) else 0


def _report_errors(res, skip_first: bool = False) -> bool:
    """Print the run's errors (run.json 'errors') to stderr; True if any. skip_first: the first one is the
    exception that stopped the run, which the command line prints itself."""
    for e in res.errors[1 if skip_first else 0:]:
        print(f"error: {e}", file=sys.stderr)
    return bool(res.errors)
