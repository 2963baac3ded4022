"""`run --adapt`'s first SLAM pass: map the input with the model about to be adapted and keep the depths of the
map's multi-view points as label-free sparse targets for the adaptation (learning/sparse_depth.py).

The pass is a child `pseudo-rgbd run` (no dense map, no viewer) with the run's own input, calibration, frames and
settings, given at most SHARE of the adaptation budget: when it runs out, it is stopped like a Ctrl-C and the map
it has so far is used. It shares the run's process group, so a Ctrl-C stops both (the parent waits for the pass to
write its map, then raises it again), and it exits by itself when the run's process dies.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..procs import PARENT_ENV

SHARE = 0.4  # of the --adapt budget, at most, for the SLAM pass (7-Scenes' 1000 frames took 25-34 s)
MIN_OBS = 3  # a map point is a target when at least this many keyframes observe it (placed by BA from 2D too;
# 7-Scenes with models/synthetic: median-scaled AbsRel of the targets 0.079 with 3, 0.113 with 2, the network 0.137)
MIN_OBS_SHORT = 2  # ... or this many, when MIN_OBS leaves half the tracked frames without targets (short clips)
MIN_PASS_S = 10.0  # a smaller share is no pass at all (starting a run takes seconds): adapt without sparse depth
STOP_WAIT_S = 60.0  # after SIGINT, seconds the pass gets to write its map before it is killed


def run_flags(args) -> list[str]:
    """The `run` options of ``args`` (a parsed `run` command line) that the pass repeats: calibration, frames,
    settings, motion model, loop closing and --deterministic."""
    flags = []
    for flag, value in (("--calib", args.calib), ("--frames", args.frames), ("--config", args.config),
                        ("--motion", args.motion)):
        if value:
            flags += [flag, str(value)]
    flags += [flag for flag, on in (("--no-loop", args.no_loop), ("--deterministic", args.deterministic)) if on]
    if args.preset != "auto":
        flags += ["--preset", args.preset]
    if args.set:
        flags += ["--set", *args.set]
    return flags


def slam_pass_command(input_path, model_dir: Path, work: Path, flags: list[str]) -> list[str]:
    """The child `pseudo-rgbd run` of the pass, with the run options ``flags``."""
    return [sys.executable, "-m", "pseudo_rgbd", "run", str(input_path), "--model", str(model_dir), "--out",
            str(work / "run"), "--save-map", str(work / "map"), "--no-dense", "--rerun", "off", "--no-progress", *flags]


def _stop(p: subprocess.Popen) -> None:
    """SIGINT (the run writes its map so far), then kill after STOP_WAIT_S."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def sparse_targets(input_path, model_dir: Path, work: Path, budget_s: float, flags: list[str]
                   ) -> tuple[Path | None, float, int]:
    """Run the pass (at most budget_s seconds, with the run options ``flags``) into ``work`` and write
    work/sparse_depth.npz. Returns (its path, or None when the pass left no map: too short a budget, or it failed,
    said on stderr; the seconds the pass took; the frames with targets). A finished pass in ``work`` is reused with
    the seconds it took then (work/pass.json: a resumed adaptation counts it once)."""
    from ..learning.sparse_depth import save_sparse_depth
    from ..slam.map_io import MANIFEST, load_map, sparse_depth_targets

    npz, record = work / "sparse_depth.npz", work / "pass.json"
    if npz.is_file() and record.is_file():
        done = json.loads(record.read_text())
        return npz, float(done["seconds"]), int(done["frames"])
    if budget_s < MIN_PASS_S:
        print(f"[adapt] no SLAM pass ({budget_s:.0f} s of the budget is too short): adapting without sparse depth",
              file=sys.stderr)
        return None, 0.0, 0
    work.mkdir(parents=True, exist_ok=True)
    log = work / "run.log"
    t0 = time.monotonic()
    with open(log, "w") as f:
        # in the run's process group: a terminal's Ctrl-C and a kill of the group reach it too; it exits by itself
        # when this process dies (procs.PARENT_ENV)
        p = subprocess.Popen(slam_pass_command(input_path, model_dir, work, flags), stdout=f, stderr=subprocess.STDOUT,
                             env={**os.environ, PARENT_ENV: str(os.getpid())})
        try:
            p.wait(budget_s)
        except subprocess.TimeoutExpired:
            print(f"[adapt] SLAM pass stopped at its share of the budget ({budget_s:.0f} s)", file=sys.stderr)
        except KeyboardInterrupt:
            _stop(p)
            raise
        _stop(p)
    if not (work / "map" / MANIFEST).is_file():
        tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.is_file() else []
        print(f"[adapt] SLAM pass left no map ({'; '.join(tail) or 'no output'}): adapting without sparse depth",
              file=sys.stderr)
        return None, time.monotonic() - t0, 0
    saved = load_map(work / "map")
    frames = sparse_depth_targets(saved, MIN_OBS)
    tracked = int(saved.sessions[-1].tracked.sum())
    if len(frames) < 0.5 * tracked:
        frames = sparse_depth_targets(saved, MIN_OBS_SHORT)
    cam = saved.camera
    save_sparse_depth(npz, cam.width, cam.height, frames)
    n = sum(len(z) for _, z in frames.values())
    seconds = time.monotonic() - t0
    record.write_text(json.dumps({"seconds": round(seconds, 3), "frames": len(frames), "points": n}) + "\n")
    print(f"[adapt] SLAM pass: {len(frames)} frames with {n} sparse depths ({seconds:.0f} s)", file=sys.stderr)
    return npz, seconds, len(frames)
