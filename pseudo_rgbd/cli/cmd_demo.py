"""`pseudo-rgbd demo`: the embedded default job, end to end on a generated video with a loop.

Generates the synthetic room (seed 0, never used for training models/synthetic), writes
video.mp4 + cam.yaml, runs `pseudo-rgbd run video.mp4 --calib cam.yaml --model models/synthetic`,
and writes report.md (ATE against the exact synthetic truth, loops, per-stage timings) and
trajectory.png (estimate vs truth, top view).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import ModelError
from ..paths import MODELS_DIR, model_source_hint, resolve_model_dir

DEMO_SEED = 0  # models/synthetic is trained on seeds >= 1
DEMO_FRAMES = 300
DEMO_SIZE = (320, 240)


def register(sub) -> None:
    p = sub.add_parser("demo", help="generate a synthetic video with a loop and run the whole pipeline on it",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="demo_out", help="output folder (default: demo_out)")
    p.add_argument("--frames", type=int, default=DEMO_FRAMES, help="number of frames to generate")
    p.add_argument("--model", default=None, help="model folder, or NAME of models/NAME (default models/synthetic)")
    p.add_argument("--depth", choices=["net", "sensor"], default="net",
                   help="net: pseudo-RGBD from the model (default); sensor: the generator's exact depth")
    p.add_argument("--rerun", choices=("off", "save", "spawn", "serve", "connect"), default="save",
                   help="as in run (default save -> recording.rrd)")
    p.add_argument("--rerun-url", default=None, help="viewer URL for --rerun connect")
    p.set_defaults(func=run_demo)


def run_demo(args) -> int:
    from ..eval.ate import ate
    from ..eval.plot import plot_trajectories
    from ..io.trajectory import read_tum
    from ..synth import generate
    from ..synth.writer import write_sequence
    from .main import main as cli_main

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.model = resolve_model_dir(args.model) if args.model else MODELS_DIR / "synthetic"
    if args.depth == "net" and not (args.model / "depth.onnx").exists():
        raise ModelError(f"model folder {args.model}: expected depth.onnx ({model_source_hint()}; or train one "
                         "with `pseudo-rgbd train`)")

    t0 = time.perf_counter()
    seq = generate("room", args.frames, DEMO_SIZE[0], DEMO_SIZE[1], seed=DEMO_SEED)
    print(f"[demo] generating {args.frames} frames of the synthetic room -> {out}")
    write_sequence(seq, out, fmt="both")  # video.mp4 + cam.yaml + groundtruth.txt (+ TUM files for --depth sensor)
    t_gen = time.perf_counter() - t0

    run_args = [str(out / "video.mp4"), "--calib", str(out / "cam.yaml"), "--out", str(out), "--rerun", args.rerun]
    if args.depth == "net":
        run_args += ["--model", str(args.model), "--preset", "synthetic"]  # configs/presets/synthetic.yaml
    else:  # the TUM folder written beside the video carries the exact depth
        run_args = [str(out), "--depth", "sensor", "--out", str(out), "--rerun", args.rerun]
    if args.rerun_url:
        run_args += ["--rerun-url", args.rerun_url]
    print("[demo] pseudo-rgbd run " + " ".join(run_args))
    rc = cli_main(["run", *run_args])
    if rc != 0:
        return rc

    gt = read_tum(out / "groundtruth.txt")
    est = read_tum(out / "trajectory.tum")
    res = ate(gt, est, align="sim3", max_diff=0.01)
    path_len = float(np.linalg.norm(np.diff(gt.positions, axis=0), axis=1).sum())
    run = json.loads((out / "run.json").read_text())
    plot_trajectories(out / "trajectory.png", res["ref"].positions, res["est_aligned"].positions,
                      title=f"demo: ATE {res['rmse']:.3f} m ({100 * res['rmse'] / path_len:.2f}% of {path_len:.1f} m)",
                      plane="xy")
    report = _report(args, res, path_len, run, t_gen, time.perf_counter() - t0)
    (out / "report.md").write_text(report)
    (out / "demo.json").write_text(json.dumps({
        "ate_rmse": res["rmse"], "ate_percent_of_path": 100 * res["rmse"] / path_len, "path_length": path_len,
        "scale": res["scale"], "pairs": res["pairs"], "frames": run.get("frames"), "loops": run.get("loops"),
        "wall_s_total": time.perf_counter() - t0, "wall_s_generate": t_gen}, indent=2))
    print(report)
    print(f"[demo] outputs in {out}/ (report.md, trajectory.png, trajectory.tum, mesh.ply, recording.rrd); "
          f"view the recording with: {Path(sys.executable).parent / 'rerun'} {out}/recording.rrd")
    return 0


def _report(args, res: dict, path_len: float, run: dict, t_gen: float, t_total: float) -> str:
    timing = run.get("timing_ms", {})
    rows = "\n".join(f"| {k} | {v:.1f} |" for k, v in timing.items())
    return f"""# pseudo-rgbd demo

Synthetic room, seed {DEMO_SEED}, {args.frames} frames at {DEMO_SIZE[0]}x{DEMO_SIZE[1]}, depth: {args.depth}
({'model ' + str(args.model) if args.depth == 'net' else 'exact generator depth'}).

| metric | value |
|---|---|
| ATE RMSE (Sim(3)-aligned) | {res['rmse']:.4f} m |
| ATE / path length | {100 * res['rmse'] / path_len:.2f} % of {path_len:.2f} m |
| Sim(3) scale (truth / estimate) | {res['scale']:.4f} |
| frames / tracked | {run.get('frames')} / {run.get('tracked')} |
| lost frames | {len(run.get('lost_frames', []))} |
| keyframes / map points | {run.get('keyframes')} / {run.get('map_points')} |
| loops closed | {run.get('loops')} |
| SLAM fps | {run.get('fps', 0):.1f} |
| wall time: generate / total | {t_gen:.1f} s / {t_total:.1f} s |

Per-stage mean time per frame (ms):

| stage | ms |
|---|---|
{rows}

![trajectory](trajectory.png)
"""
