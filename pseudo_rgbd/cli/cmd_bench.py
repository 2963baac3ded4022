"""`pseudo-rgbd bench kitti|tum|7scenes`: run every sequence of a benchmark, evaluate it, write one report.

Each sequence runs as its own `pseudo-rgbd run` process into OUT/runs/NAME (its log in run.log); a sequence
finished with the same command is not run again (--force re-runs), so an interrupted bench resumes, and Ctrl-C
leaves every finished sequence evaluated. --jobs N runs N sequences at once, the CPU cores divided between them
(OMP threads; the report says how many each run had).

kitti: ROOT/sequences/NN with ROOT/poses/NN.txt; OUT/results/NN.txt (indexed KITTI format, as kitti-odom-eval
reads it); t_err %, r_err deg/100 m, ATE and RPE from `eval kitti` (7-DoF alignment for pseudo-RGBD, whose scale
is the network's, 6-DoF for sensor depth). Published numbers sit beside it where they exist: the reference values
of kitti-odom-eval's example (the shared data README) and the thesis' Table 3.4 (09, 10), and the published
ORB-SLAM2 stereo / DF-VO trajectories evaluated on the same frames. tum / 7scenes: folders with ground truth;
ATE (Sim(3) for pseudo-RGBD, SE(3) for sensor depth) and RPE from `eval ate`.

Sessions (tum / 7scenes): --map-frames A:B maps those frames first, then --frames runs in that map (--load-map),
scored over both sessions' frames of the joint map, or with --localize only localised and scored with the mapping
session's alignment. --stream HZ serves each folder as a live MJPEG stream from 127.0.0.1 and runs on its URL
(latency, dropped frames; the ground truth matched by frame).

--peer orbslam3 also runs ORB-SLAM3 on the same frames (RGB-D beside sensor depth, monocular beside pseudo-RGBD,
paced to the frame rate as its example programs are) when its runner is installed: $PSEUDO_RGBD_ORBSLAM3, else
peers/orbslam3/run.sh beside the data folder (../shared/peers in the project's layout). It is a separate program,
never a dependency; its trajectory is evaluated here exactly as ours, and its rows sit beside ours.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ConfigError, SequenceError, TrajectoryError
from ..paths import PRESETS

SUITES = ("kitti", "tum", "7scenes")
PEERS = ("orbslam3",)
PEER_ENV = "PSEUDO_RGBD_ORBSLAM3"  # path of the peer's run.sh
# published KITTI odometry numbers, unchanged: (method, t_err %, r_err deg/100 m, ATE m, source)
PUBLISHED_KITTI = {
    "09": [("kitti-odom-eval example, 7-DoF", 2.884112511407129, 0.24905618674615418, 8.38661922878607,
            "shared data README (kitti-odom-eval-example0)"),
           ("Pseudo-RGBD SLAM (Pose CNN)", 5.08, 1.05, 13.40, "thesis Table 3.4"),
           ("SC-Depth", 7.31, 3.05, 23.56, "thesis Table 3.4")],
    "10": [("kitti-odom-eval example, 7-DoF", 3.297839536933298, 0.3045899519453301, 6.630158107185018,
            "shared data README (kitti-odom-eval-example0)"),
           ("Pseudo-RGBD SLAM (Pose CNN)", 4.32, 2.34, 7.99, "thesis Table 3.4"),
           ("SC-Depth", 7.79, 4.90, 12.00, "thesis Table 3.4")],
}
# frames of each official KITTI odometry sequence: published rows are shown only beside a ground truth of this length
# (a generated sequence named 00 is not KITTI 00)
KITTI_FRAMES = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
                "08": 4071, "09": 1591, "10": 1201}
PUBLISHED_TRAJECTORIES = (("ORB-SLAM2 stereo", "orbslam2-stereo-kitti", "6dof"),
                          ("DF-VO stereo", "dfvo-stereo-kitti", "6dof"))  # trajectories/FOLDER/NN.txt


_SELF = [sys.executable, "-m", "pseudo_rgbd"]  # this package as a child process


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run and evaluate a benchmark (KITTI odometry, TUM RGB-D, 7-Scenes)",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("suite", choices=SUITES, help="kitti: an odometry root; tum / 7scenes: sequence folders")
    p.add_argument("--root", nargs="+", required=True, metavar="PATH",
                   help="kitti: the KITTI odometry folder (sequences/, poses/); tum / 7scenes: one or more folders")
    p.add_argument("--seqs", nargs="+", default=None, metavar="NN",
                   help="kitti: sequences, e.g. 09 10 or 00-10 (default: every sequence with ground truth)")
    p.add_argument("--model", default=None, help="model folder (default: what `run` picks for each sequence)")
    p.add_argument("--depth", choices=("net", "sensor"), default="net", help="depth source (default net)")
    p.add_argument("--frames", default=None, metavar="A:B:C", help="frame selection of every sequence")
    p.add_argument("--calib", default=None, help="calibration for every sequence (default: each sequence's own)")
    p.add_argument("--preset", choices=("auto", *PRESETS), default="auto",
                   help="run's settings preset for every sequence (default auto: what `run` picks for each)")
    p.add_argument("--jobs", type=int, default=1, help="sequences run at once (default 1)")
    p.add_argument("--out", default="out/bench", help="output folder (default out/bench)")
    p.add_argument("--force", action="store_true", help="run finished sequences again")
    p.add_argument("--dense", action="store_true", help="also build the dense map (default --no-dense)")
    p.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                   help="config overrides passed to run")
    p.add_argument("--map-frames", default=None, metavar="A:B:C",
                   help="tum / 7scenes: first map these frames of every sequence (--save-map), then run --frames in "
                        "that map (--load-map): ATE over both sessions' frames (their joint map, `map export`)")
    p.add_argument("--stream", type=float, default=None, metavar="HZ",
                   help="tum / 7scenes, network depth: serve each sequence's frames as a live MJPEG stream from "
                        "127.0.0.1 at HZ and run on the stream (a camera's case: frames dropped while tracking is "
                        "behind); latency and dropped frames join the row, the ground truth is matched by frame")
    p.add_argument("--localize", action="store_true",
                   help="with --map-frames: the second session only localises (run --localize); its ATE uses the "
                        "mapping session's alignment to the ground truth (one alignment for both)")
    p.add_argument("--peer", choices=PEERS, default=None,
                   help="also run this peer on the same frames when it is installed (see the description)")
    p.add_argument("--peer-timeout", type=float, default=900.0, metavar="S",
                   help="a peer run that has not finished after S seconds is stopped and reported as failed "
                        "(default 900: a whole KITTI sequence paced at 10 Hz takes under 500)")
    p.add_argument("--peer-unpaced", action="store_true",
                   help="feed the monocular peer frames as fast as it takes them (its frame rate; it may lose "
                        "tracking on 2 cores) instead of at the sequence's rate")
    p.set_defaults(func=bench)


@dataclass
class Item:
    """One sequence of a bench: its name, input path, ground truth (KITTI pose file, or None: the run's own)."""

    name: str
    input: Path
    gt: Path | None = None
    row: dict = field(default_factory=dict)


def _expand_seqs(specs: list[str]) -> list[str]:
    out: list[str] = []
    for s in specs:
        a, _, b = s.partition("-")
        if not a.isdigit() or (b and not b.isdigit()):
            raise ConfigError(f"--seqs {s}: expected sequence numbers such as 09 or a range such as 00-10")
        out += [f"{i:02d}" for i in range(int(a), int(b or a) + 1)]
    return out


def _items(args) -> list[Item]:
    if args.suite == "kitti":
        if len(args.root) != 1:
            raise ConfigError("bench kitti: --root takes one KITTI odometry folder (with sequences/ and poses/)")
        root = Path(args.root[0])
        if not (root / "sequences").is_dir() or not (root / "poses").is_dir():
            raise SequenceError(f"{root}: expected a KITTI odometry folder with sequences/NN and poses/NN.txt")
        seqs = _expand_seqs(args.seqs) if args.seqs else sorted(
            p.name for p in (root / "sequences").iterdir() if (root / "poses" / f"{p.name}.txt").is_file())
        items = []
        for s in seqs:
            if not (root / "sequences" / s).is_dir() or not (root / "poses" / f"{s}.txt").is_file():
                raise SequenceError(f"{root}: sequence {s} needs sequences/{s}/ and poses/{s}.txt")
            items.append(Item(s, root / "sequences" / s, root / "poses" / f"{s}.txt"))
        return items
    if args.seqs:
        raise ConfigError(f"bench {args.suite}: --seqs is for kitti; list the folders with --root")
    names = [Path(r).resolve().name for r in args.root]
    return [Item(n if names.count(n) == 1 else f"{k:02d}-{n}", Path(r)) for k, (n, r) in
            enumerate(zip(names, args.root))]


def _run_command(args, item: Item, run_dir: Path, frames: str | None = None,
                 stream: tuple[str, Path] | None = None) -> list[str]:
    """The `run` command of one sequence into run_dir: the evaluated session (frames None: --frames, in the
    mapping session's map with --map-frames), or the mapping session of --map-frames (frames = args.map_frames);
    stream (URL, calibration file): run on the stream that serves the sequence's frames instead."""
    mapping = frames is not None
    src, frames, calib = (stream[0], None, stream[1]) if stream else (item.input, frames or args.frames, args.calib)
    cmd = ["run", str(src), "--out", str(run_dir), "--no-progress", "--rerun", "off", "--depth", args.depth]
    for flag, v in (("--model", args.model), ("--frames", frames), ("--calib", calib),
                    ("--preset", None if args.preset == "auto" else args.preset)):
        if v:
            cmd += [flag, str(v)]
    if not args.dense:
        cmd.append("--no-dense")
    if args.map_frames:
        if mapping:
            cmd += ["--save-map", str(_map_dir(run_dir))]
        else:
            cmd += ["--load-map", str(_map_dir(_mapping_dir(run_dir.parent, item)))]
            cmd += ["--localize"] if args.localize else ["--save-map", str(_map_dir(run_dir))]
    if args.set:
        cmd += ["--set", *args.set]
    return cmd


def _mapping_dir(runs: Path, item: Item) -> Path:
    """The mapping session's run folder of --map-frames (beside the evaluated run's)."""
    return runs / f"{item.name}-mapping"


def _map_dir(run_dir: Path) -> Path:
    return run_dir / "map"


def _finished(args, folder: Path, cmd: list[str], output: str) -> bool:
    """Whether folder/bench.json says cmd finished there (exit 0) and folder/output exists (not with --force);
    otherwise the folder is made ready for a new start (its old mark removed)."""
    mark = folder / "bench.json"
    if not args.force and mark.is_file():
        done = json.loads(mark.read_text())
        if done.get("command") == cmd and done.get("rc") == 0 and (folder / output).is_file():
            return True
    folder.mkdir(parents=True, exist_ok=True)
    _unmark(folder)
    return False


def _unmark(folder: Path) -> None:
    """Remove folder's bench mark: what ran there counts as unfinished (runs again)."""
    (folder / "bench.json").unlink(missing_ok=True)


def _call(args, label: str, argv: list[str], folder: Path, cmd: list[str], output: str, log_name: str,
          env: dict | None = None, timeout: float | None = None, **mark) -> int | None:
    """Run argv (``label`` + cmd on stderr) with its output in folder/log_name unless cmd already finished there
    (_finished: None), then mark folder/bench.json with cmd, the exit code and ``mark``; a Ctrl-C of the child
    interrupts the bench. ``timeout`` (s): the child and its children are stopped after it (exit code 124).
    Returns the exit code."""
    if _finished(args, folder, cmd, output):
        return None
    print(f"{label} {' '.join(cmd)}", file=sys.stderr, flush=True)
    with open(folder / log_name, "w") as log:
        if timeout is None:
            rc = subprocess.call(argv, stdout=log, stderr=subprocess.STDOUT, env=env)
        else:
            rc = _call_with_timeout(argv, log, env, timeout)
    if rc == 124 and timeout is not None:
        print(f"{label}: did not finish in {timeout:g} s; stopped", file=sys.stderr)
    elif rc == 130 or rc < 0:
        raise KeyboardInterrupt
    (folder / "bench.json").write_text(json.dumps({"command": cmd, "rc": rc, **mark}, indent=2) + "\n")
    return rc


def _call_with_timeout(argv: list[str], log, env: dict | None, timeout: float) -> int:
    """argv in its own process group, stopped with all its children (SIGTERM, then SIGKILL) after timeout
    seconds (124) or when the bench is interrupted (the interruption goes on)."""
    import signal

    p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def stop() -> None:
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, None)):
            try:
                os.killpg(p.pid, sig)
                p.wait(wait)
                return
            except ProcessLookupError:
                return
            except subprocess.TimeoutExpired:
                continue

    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        stop()
        return 124
    except KeyboardInterrupt:
        stop()
        raise


def _run(args, item: Item, out: Path, cores: int) -> bool:
    """Run one sequence unless it finished with the same command (with --map-frames: its mapping session first,
    and the evaluated session again whenever the mapping session ran); True if its outputs are complete."""
    run_dir = out / "runs" / item.name
    env = dict(os.environ, OMP_NUM_THREADS=str(cores))
    if args.map_frames:
        mapping = _mapping_dir(out / "runs", item)
        cmd = _run_command(args, item, mapping, frames=args.map_frames)
        rc = _call(args, f"[bench] {item.name} (mapping session): pseudo-rgbd", [*_SELF, *cmd], mapping, cmd,
                   "trajectory.tum", "run.log", env, cores=cores)
        if rc is not None and not _ran_ok(item, mapping, rc):
            return False
        if rc is not None:
            _unmark(run_dir)  # a new map: the session in it runs again
    cmd = _run_command(args, item, run_dir)
    if args.stream:
        return _run_stream(args, item, run_dir, cmd, env, cores)
    rc = _call(args, f"[bench] {item.name}: pseudo-rgbd", [*_SELF, *cmd], run_dir, cmd, "trajectory.tum", "run.log",
               env, cores=cores)
    if rc is None:
        return True
    if rc == 0 and args.map_frames and not args.localize:
        return _export_joint(item, run_dir, _mapping_dir(out / "runs", item))
    return _ran_ok(item, run_dir, rc)


def _export_joint(item: Item, run_dir: Path, mapping: Path) -> bool:
    """run_dir/joint/: the joint map's frames of both sessions (`map export --format tum`) and their ground truth
    (the mapping session's, then the second's). False (the session marked unfinished) if the export failed."""
    from ..io.trajectory import Trajectory, read_tum, write_tum

    with open(run_dir / "export.log", "w") as log:
        rc = subprocess.call([*_SELF, "map", "export", str(_map_dir(run_dir)), "--format", "tum", "--out",
                              str(run_dir / "joint")], stdout=log, stderr=subprocess.STDOUT)
    if rc != 0:
        _unmark(run_dir)
        print(f"[bench] {item.name}: map export failed (exit {rc}, {run_dir / 'export.log'})", file=sys.stderr)
        return False
    gt1, gt2 = read_tum(_ground_truth(mapping, item)), read_tum(_ground_truth(run_dir, item))
    write_tum(run_dir / "joint" / "groundtruth.tum",
              Trajectory(np.concatenate([gt1.stamps, gt2.stamps]), np.concatenate([gt1.poses, gt2.poses])))
    return True


def _run_stream(args, item: Item, run_dir: Path, cmd: list[str], env: dict, cores: int) -> bool:
    """--stream: the sequence's frames served at args.stream Hz and `run` on the stream's URL (with the sequence's
    calibration, written to run_dir/stream-cam.yaml); then run_dir/groundtruth.tum: the ground truth of each frame
    that was tracked (not dropped), at its stamp. The bench mark records cmd (the folder, not the URL) and the rate."""
    from ..camera.calib import write_plain_yaml
    from ..io.sequences import open_sequence
    from ..io.stream_server import MjpegServer
    from ..io.trajectory import Trajectory, read_tum, write_tum

    cmd = [*cmd, "--stream", f"{args.stream:g}"]  # what the mark records: bench's stream of that folder
    if _finished(args, run_dir, cmd, "groundtruth.tum"):
        return True
    seq = open_sequence(item.input, frames=args.frames, calib=args.calib)
    seq.read_depth = False  # the stream serves colour only
    gt = seq.gt_poses()
    if gt is None:
        raise SequenceError(f"{item.input}: no ground truth to score the stream against")
    cam = run_dir / "stream-cam.yaml"
    write_plain_yaml(seq.camera, cam)
    with MjpegServer([fd.image for fd in seq], args.stream) as server:
        argv = _run_command(args, item, run_dir, stream=(server.url, cam))
        rc = _call(args, f"[bench] {item.name}: served at {server.url}, pseudo-rgbd", [*_SELF, *argv], run_dir, cmd,
                   "trajectory.tum", "run.log", env, cores=cores)
    if rc != 0:
        return _ran_ok(item, run_dir, rc)
    info = json.loads((run_dir / "run.json").read_text())
    est = read_tum(run_dir / "trajectory.tum")
    kept = sorted(set(range(len(gt))) - set(info["dropped_frames"]))
    if info["input_frames"] != len(gt) or len(kept) != len(est):
        _unmark(run_dir)
        raise SequenceError(f"{run_dir / 'run.json'}: {info['input_frames']} frames arrived, {len(est)} poses for "
                            f"{len(kept)} frames not dropped; expected the {len(gt)} frames served, one pose each")
    write_tum(run_dir / "groundtruth.tum", Trajectory(est.stamps, gt[kept]))
    return True


def _ran_ok(item: Item, run_dir: Path, rc: int) -> bool:
    """rc == 0, else the run's last log line is printed."""
    if rc != 0:
        tail = (run_dir / "run.log").read_text().strip().splitlines()[-1:] or ["no output"]
        print(f"[bench] {item.name}: run failed (exit {rc}): {tail[0]}", file=sys.stderr)
    return rc == 0


def _kitti_metrics(item: Item, traj: Path, res_path: Path, align: str) -> tuple[dict, np.ndarray]:
    """t_err, r_err, ATE, RPE of a TUM trajectory (KITTI times as stamps) against the sequence's poses; writes it
    as indexed KITTI results to res_path. Returns (metrics, the frame index of each pose)."""
    from ..eval.kitti_odometry import evaluate_kitti
    from ..io.trajectory import Trajectory, read_kitti, read_tum, write_kitti

    est = read_tum(traj)
    times = np.loadtxt(item.input / "times.txt", ndmin=1)
    idx = np.searchsorted(times, est.stamps)
    idx = np.clip(idx, 0, len(times) - 1)
    near = np.where(np.abs(times[np.maximum(idx - 1, 0)] - est.stamps) < np.abs(times[idx] - est.stamps),
                    np.maximum(idx - 1, 0), idx)
    if np.abs(times[near] - est.stamps).max() > 1e-6:
        raise SequenceError(f"{traj}: stamps not in {item.input / 'times.txt'}")
    res_path.parent.mkdir(parents=True, exist_ok=True)
    write_kitti(res_path, Trajectory(near.astype(np.float64), est.poses), indexed=True)
    r = evaluate_kitti(read_kitti(item.gt), read_kitti(res_path), align=align)
    return {**r.to_dict(), "results": str(res_path), "_xyz": (r.gt.positions, r.est.positions)}, near


def _kitti_row(args, item: Item, out: Path) -> dict:
    from ..eval.kitti_odometry import evaluate_kitti
    from ..io.trajectory import read_kitti

    align = "6dof" if args.depth == "sensor" else "7dof"
    metrics, near = _kitti_metrics(item, out / "runs" / item.name / "trajectory.tum",
                                   out / "results" / f"{item.name}.txt", align)
    gt = read_kitti(item.gt)
    row = {"name": item.name, "align": align, **metrics}
    published: list[dict] = []
    row["published"] = published
    if len(gt) != KITTI_FRAMES.get(item.name):
        return row  # not the official sequence of that number
    frames = set(near.tolist())
    for method, t, rr, a, src in PUBLISHED_KITTI.get(item.name, []):
        published.append({"method": method, "t_err": t, "r_err": rr, "ate": a, "source": src, "frames": "all"})
    from ..paths import data_dir

    for method, folder, al in PUBLISHED_TRAJECTORIES:
        f = data_dir() / "trajectories" / folder / f"{item.name}.txt"
        if f.is_file():
            pub = read_kitti(f)
            keep = np.array([int(s) in frames for s in pub.stamps])
            if keep.sum() >= 2:
                pr = evaluate_kitti(gt, pub.subset(np.flatnonzero(keep)), align=al).to_dict()
                published.append({"method": method, "t_err": pr["t_err"], "r_err": pr["r_err"], "ate": pr["ate"],
                                  "source": f"trajectories/{folder}/{item.name}.txt, evaluated here on the same "
                                            f"frames, {al}",
                                  "frames": "same"})
    return row


def _folder_metrics(ref_path: Path, est_path: Path, align: str, transform: np.ndarray | None = None) -> dict:
    """ATE (est aligned with ``align``, or moved by ``transform``: eval.ate.ate) and RPE of est against ref."""
    from ..eval.ate import ate, rpe
    from ..io.trajectory import read_tum

    ref, est = read_tum(ref_path), read_tum(est_path)
    a = ate(ref, est, align=align, transform=transform)
    r = rpe(ref, est, align=align)
    return {"ate": a["rmse"], "ate_pairs": a["pairs"], "scale": a["scale"], "rpe_trans": r["trans"]["rmse"],
            "rpe_rot": r["rot"]["rmse"], "_xyz": (a["ref"].positions, a["est_aligned"].positions)}


def _ground_truth(run_dir: Path, item: Item) -> Path:
    gt_path = run_dir / "groundtruth.tum"
    if not gt_path.is_file():
        raise SequenceError(f"{item.input}: no ground truth (the run wrote no groundtruth.tum)")
    return gt_path


def _folder_row(args, item: Item, out: Path) -> dict:
    run_dir = out / "runs" / item.name
    gt_path = _ground_truth(run_dir, item)
    align = "se3" if args.depth == "sensor" else "sim3"
    if not args.map_frames:
        return {"name": item.name, "align": align, **_folder_metrics(gt_path, run_dir / "trajectory.tum", align)}
    if not args.localize:  # both sessions' frames of the joint map (_run exported them)
        m = _folder_metrics(run_dir / "joint" / "groundtruth.tum", run_dir / "joint" / "trajectory.tum", align)
        return {"name": item.name, "align": f"{align}, both sessions", **m}
    from ..eval.ate import ate
    from ..io.trajectory import read_tum

    mapping = _mapping_dir(out / "runs", item)
    first = ate(read_tum(_ground_truth(mapping, item)), read_tum(mapping / "trajectory.tum"), align=align)
    # the localising session scored with the mapping session's alignment (one alignment for both)
    m = _folder_metrics(gt_path, run_dir / "trajectory.tum", align, transform=first["transform"])
    return {"name": item.name, "align": f"{align} of the mapping session", **m, "mapping_ate": first["rmse"]}


# ----------------------------------------------------------------------------- the peer (ORB-SLAM3)
def peer_script() -> Path | None:
    """The ORB-SLAM3 runner: $PSEUDO_RGBD_ORBSLAM3, else peers/orbslam3/run.sh beside the data folder; None when
    neither exists."""
    from ..paths import data_dir

    env = os.environ.get(PEER_ENV)
    if env:
        if not Path(env).is_file():
            raise ConfigError(f"${PEER_ENV}={env}: expected the path of ORB-SLAM3's run.sh")
        return Path(env)
    f = data_dir().parent / "peers" / "orbslam3" / "run.sh"
    return f if f.is_file() else None


def _peer_mode(args) -> str:
    return "rgbd" if args.depth == "sensor" else "mono"


def _peer_command(args, item: Item, peer_dir: Path) -> list[str]:
    mode = _peer_mode(args)
    cmd = ["--mode", mode, "--out", str(peer_dir)]
    if args.suite == "kitti":
        cmd += ["--dataset", "kitti", "--path", str(item.input.parent.parent), "--seq", item.name]
    else:
        cmd += ["--dataset", args.suite, "--path", str(item.input)]
    if args.frames:
        cmd += ["--frames", args.frames]
    if args.calib:
        cmd += ["--calib", str(args.calib)]
    elif args.suite == "7scenes":  # the peer's own default focal length is not the sequence's: pass ours
        from ..io.sequences import open_sequence

        cmd += ["--fx", f"{open_sequence(item.input).camera.fx:.6g}"]
    if mode == "mono" and not args.peer_unpaced:
        cmd.append("--paced")  # free-running monocular ORB-SLAM3 loses tracking on 2 cores (its README)
    return cmd


def _run_peer(args, item: Item, out: Path, script: Path) -> bool:
    """Run the peer on one sequence unless it finished with the same command; True if it wrote a trajectory."""
    peer_dir = out / "peer" / item.name
    cmd = _peer_command(args, item, peer_dir)
    rc = _call(args, f"[bench] {item.name}: ORB-SLAM3", ["bash", str(script), *cmd], peer_dir, cmd, "est.txt",
               "peer.log", timeout=args.peer_timeout)
    if rc is None:
        return True
    ok = rc == 0 and (peer_dir / "est.txt").is_file() and (peer_dir / "summary.json").is_file()
    if not ok:
        print(f"[bench] {item.name}: ORB-SLAM3 failed (exit {rc}; see {peer_dir / 'peer.log'})", file=sys.stderr)
    return ok


def _peer_row(args, item: Item, out: Path) -> dict:
    """The peer's run of one sequence, evaluated as ours (same evaluator, alignment and reference)."""
    peer_dir = out / "peer" / item.name
    summary = json.loads((peer_dir / "summary.json").read_text())
    mode = _peer_mode(args)
    if args.suite == "kitti":
        align = "6dof" if mode == "rgbd" else "7dof"
        metrics, _ = _kitti_metrics(item, peer_dir / "est.txt", out / "peer" / "results" / f"{item.name}.txt",
                                    align)
    else:
        align = "se3" if mode == "rgbd" else "sim3"
        metrics = _folder_metrics(peer_dir / "gt.txt", peer_dir / "est.txt", align)
    row = {"name": item.name, "method": f"ORB-SLAM3 {'RGB-D' if mode == 'rgbd' else 'monocular'}", "align": align,
           **metrics, "frames": summary.get("frames"), "tracked": summary.get("tracked_ok"),
           "fps": summary.get("fps_loop"), "paced": bool(summary.get("paced")), "maps": 1}
    ape = peer_dir / "ape.json"
    if ape.is_file():  # a monocular run that re-initialised: its maps, and the largest alone (the peer's evo)
        a = json.loads(ape.read_text())
        row["maps"] = int(a.get("segments", 1))
        if row["maps"] > 1 and isinstance(a.get("est_largest_seg"), dict):
            row["ate_largest_map"] = a["est_largest_seg"].get("rmse")
            row["largest_map_frames"] = a["est_largest_seg"].get("pairs")
    return row


def _row(args, item: Item, out: Path) -> dict:
    row = _kitti_row(args, item, out) if args.suite == "kitti" else _folder_row(args, item, out)
    info = json.loads((out / "runs" / item.name / "run.json").read_text())
    mark = json.loads((out / "runs" / item.name / "bench.json").read_text())
    row.update(frames=info["frames"], tracked=info["tracked"], fps=info["fps"], wall_s=info["wall_s"],
               cores=mark.get("cores"), model=info.get("model"))
    if args.stream:
        lat = info.get("latency_ms") or {}
        row.update(stream_hz=args.stream, latency_median=lat.get("median"), latency_p95=lat.get("p95"),
                   dropped=len(info["dropped_frames"]), input_frames=info["input_frames"])
    if args.map_frames:
        first = json.loads((_mapping_dir(out / "runs", item) / "run.json").read_text())
        row.update(mapping_frames=first["frames"], mapping_tracked=first["tracked"],
                   relocalizations=info["relocalizations"], segments=info["stats"]["segments"])
    return row


def _plot(args, row: dict, peer_row: dict | None, out: Path) -> None:
    """OUT/plots/NAME.png: top view of the ground truth, our aligned trajectory and the peer's (KITTI: x-z;
    folders: the ground truth's two largest extents); the row gets its path. Pops the rows' positions."""
    from ..eval.plot import plot_trajectories

    gt, est = row.pop("_xyz")
    extra = [] if peer_row is None else [(peer_row["method"], peer_row.pop("_xyz")[1])]
    path = plot_trajectories(out / "plots" / f"{row['name']}.png", gt, est,
                             title=f"{row['name']}: ATE {_fmt(row.get('ate'))} m",
                             plane="xz" if args.suite == "kitti" else "auto",
                             labels=("Ground truth", f"pseudo-rgbd ({args.depth})"), extra=extra)
    row["plot"] = str(path)


_DIGITS = {"fps": 1, "latency_median": 1, "latency_p95": 1, "dropped": 0}  # report.md decimals (default 3)


def _fmt(v, nd=3) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def _mean(rows: list[dict], keys) -> dict:
    return {k: float(np.mean([r[k] for r in rows if r.get(k) is not None]))
            for k in keys if any(r.get(k) is not None for r in rows)}


def _report(args, rows: list[dict], failed: list[str], out: Path, cores: int, peer: dict | None = None) -> None:
    kitti = args.suite == "kitti"
    keys = ("t_err", "r_err", "ate", "rpe_trans", "rpe_rot", "fps") if kitti else ("ate", "rpe_trans", "rpe_rot", "fps")
    if args.stream:
        keys += ("latency_median", "latency_p95", "dropped")
    mean = _mean(rows, keys)
    doc = {"suite": args.suite, "depth": args.depth, "model": args.model, "frames": args.frames, "jobs": args.jobs,
           "map_frames": args.map_frames, "localize": bool(args.localize),
           "cores_per_run": cores, "rows": rows, "mean": mean, "failed": failed}
    if peer is not None:
        doc["peer"] = {**peer, "mean": _mean(peer["rows"], keys)}
    (out / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    head = {"t_err": "t_err (%)", "r_err": "r_err (°/100 m)", "ate": "ATE (m)", "rpe_trans": "RPE (m)",
            "rpe_rot": "RPE (°)", "fps": "frames/s", "latency_median": "latency median (ms)",
            "latency_p95": "latency p95 (ms)", "dropped": "dropped"}
    net = args.depth == "net"
    alignment = ("7-DoF" if net else "6-DoF") if kitti else ("Sim(3)" if net else "SE(3)")
    lines = [f"# bench {args.suite} (depth {args.depth}, {alignment} alignment)", "",
             f"{len(rows)} sequences, {args.jobs} at a time, {cores} core(s) each; frames {args.frames or 'all'}; "
             "top views in plots/NAME.png.", *_sessions_line(args),
             *(["", f"Each sequence served as a live MJPEG stream at {args.stream:g} Hz from 127.0.0.1; frames that "
                     "arrived while tracking was busy were dropped (the dropped column), latency is frame read to "
                     "pose."] if args.stream else []), "",
             "| sequence | tracked | " + " | ".join(head[k] for k in keys) + " |",
             "|---|---|" + "---|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['name']} | {r['tracked']}/{r['frames']} | " + " | ".join(
            _fmt(r.get(k), _DIGITS.get(k, 3)) for k in keys) + " |")
        for p in r.get("published", []):
            lines.append(f"| {r['name']} {p['method']} ({p['source']}) | {p['frames']} | {_fmt(p['t_err'])} | "
                         f"{_fmt(p['r_err'])} | {_fmt(p['ate'])} | | | |")
        for p in (peer or {}).get("rows", []):
            if p["name"] == r["name"]:
                maps = ""
                if p.get("maps", 1) > 1:
                    maps = (f", {p['maps']} maps (the largest: {p.get('largest_map_frames')} frames, ATE "
                            f"{_fmt(p.get('ate_largest_map'))})")
                lines.append(f"| {r['name']} {p['method']}{', paced' if p['paced'] else ''} | "
                             f"{p['tracked']}/{p['frames']}{maps} | " + " | ".join(
                                 _fmt(p.get(k), _DIGITS.get(k, 3)) for k in keys) + " |")
    if rows:
        lines.append("| **mean** | | " + " | ".join(_fmt(mean.get(k), _DIGITS.get(k, 3)) for k in keys) + " |")
    if peer is not None and peer["rows"]:
        pm = doc["peer"]["mean"]
        lines.append("| **ORB-SLAM3 mean** | | " + " | ".join(_fmt(pm.get(k), _DIGITS.get(k, 3))
                                                          for k in keys) + " |")
    if peer is not None and peer.get("note"):
        lines += ["", f"ORB-SLAM3: {peer['note']}"]
    if kitti and any(r.get("segments") == 0 for r in rows):
        lines += ["", "t_err / r_err: – where a sequence has no complete 100–800 m segment."]
    if failed:
        lines += ["", f"Failed runs (see OUT/runs/NAME/run.log): {', '.join(failed)}."]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _sessions_line(args) -> list[str]:
    if not args.map_frames:
        return []
    if args.localize:
        return ["", f"Frames {args.map_frames} mapped first; the rows localise {args.frames or 'all frames'} in that map "
                    "(tracked = the localising session's), ATE with the mapping session's alignment."]
    return ["", f"Frames {args.map_frames} mapped first, then {args.frames or 'all frames'} in that map (tracked = the "
                "second session's); ATE over both sessions' frames of the joint map."]


def _peers(args, items: list[Item], out: Path) -> dict:
    """Run the peer on every sequence, one at a time after ours (each alone on the machine, as ours with --jobs 1)."""
    script = peer_script()
    if script is None:
        note = (f"not installed (set ${PEER_ENV} to its run.sh); no ORB-SLAM3 rows")
        print(f"[bench] ORB-SLAM3 {note}", file=sys.stderr)
        return {"method": "orbslam3", "rows": [], "note": note}
    done, failed, interrupted = [], [], False
    try:
        for it in items:
            (done if _run_peer(args, it, out, script) else failed).append(it.name)
    except KeyboardInterrupt:
        interrupted = True
        print("[bench] interrupted: reporting ORB-SLAM3's finished sequences", file=sys.stderr)
    rows = []
    for it in items:
        if it.name in done:
            try:
                rows.append(_peer_row(args, it, out))
            except (OSError, ValueError, KeyError, SequenceError, TrajectoryError) as e:  # its files, not ours
                print(f"[bench] {it.name}: ORB-SLAM3's outputs cannot be evaluated: {e}", file=sys.stderr)
                failed.append(it.name)
    note = f"{script}; failed on {', '.join(failed)}" if failed else str(script)
    return {"method": "orbslam3", "script": str(script), "rows": rows, "failed": failed, "note": note,
            "interrupted": interrupted}


def bench(args) -> int:
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: expected at least 1")
    if args.localize and not args.map_frames:
        raise ConfigError("--localize: localises in a map made first; pass --map-frames A:B")
    if args.map_frames and args.suite == "kitti":
        raise ConfigError("--map-frames: for tum / 7scenes folders (bench kitti has no sessions)")
    if args.stream is not None:
        if args.stream <= 0 or args.suite == "kitti" or args.depth == "sensor" or args.map_frames or args.peer:
            raise ConfigError(f"--stream {args.stream:g}: expected a positive rate, for tum / 7scenes folders with "
                              "network depth (a stream carries colour only), without --map-frames or --peer")
    if args.map_frames and args.peer:
        raise ConfigError("--map-frames: ORB-SLAM3 is not run in sessions here; leave out --peer")
    items = _items(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = min(args.jobs, len(items))
    cores = max(1, (os.cpu_count() or 1) // jobs)
    ok: dict[str, bool] = {}
    try:
        with ThreadPoolExecutor(jobs) as pool:
            for item, done in zip(items, pool.map(lambda it: _run(args, it, out, cores), items)):
                ok[item.name] = done
    except KeyboardInterrupt:
        print("[bench] interrupted: reporting the finished sequences", file=sys.stderr)
    peer = None
    if args.peer and len(ok) == len(items):
        peer = _peers(args, items, out)
    rows = [_row(args, it, out) for it in items if ok.get(it.name)]
    by_name = {r["name"]: r for r in (peer or {}).get("rows", [])}
    for r in rows:
        _plot(args, r, by_name.get(r["name"]), out)
    for r in by_name.values():
        r.pop("_xyz", None)
    failed = [n for n, d in ok.items() if not d]
    _report(args, rows, failed, out, cores, peer)
    print((out / "report.md").read_text())
    print(f"wrote {out / 'report.md'} and {out / 'report.json'}")
    if len(ok) < len(items) or (peer or {}).get("interrupted"):
        return 130
    return 1 if failed else 0
