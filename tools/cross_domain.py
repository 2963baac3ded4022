#!/usr/bin/env python
"""Cross-domain protocol (issue: pseudo-RGBD on video it has never seen): every row runs a model on a scene it
did not see in training, with the defaults, then again after test-time adaptation on that video (`run --adapt`,
no labels), with ORB-SLAM3 monocular (and RGB-D where the sequence has depth) side by side on the same frames.

    .venv/bin/python tools/cross_domain.py [--train] [--out out/cross_domain] [--only ROW ...] [--adapt 10]
        [--runs 1] [--no7 MODEL] [--nokitti MODEL] [--general MODEL] [--no-peer] [--peer-timeout 600] [--force]

Rows (the model of each row but kitti07-own never saw its scene; say so in its model.json):
  7scenes     7-Scenes redkitchen frames 0-999 with --no7 (default runs/no7scenes-export: configs/train/no7scenes.yaml,
              synthetic scenes + KITTI 07 (kept by models/kitti's depth) from the models/synthetic weights, trained
              by --train (resumable; it writes trained_on / never_saw into its model.json);
              models/synthetic, trained on rendered rooms only, until it exists)
  kitti07     KITTI 07 frames 0-159 with --nokitti (default models/general: trained leave-KITTI-out)
  kitti07-own KITTI 07 frames 0-159 with models/kitti (trained on those frames: the in-domain reference)
  handheld    synthetic fast-rotation handheld, seed 0, 300 frames 640x480 (exact ground truth), with --general
              (default models/general, the model `run` picks for a video; it never saw seed 0)
Resumable: a finished run (its ate.json exists, made by the same model) is not run again unless --force; the
repeats of an adapted row (--runs) reuse its first run's adapted model. ORB-SLAM3 mono on KITTI is paced to 10 Hz
(unpaced it loses tracking on 2 cores), so its fps there is the pacing's. Prints a Markdown table and
writes OUT/table.md + OUT/results.json. ORB-SLAM3 runs via ../shared/peers/orbslam3/run.sh when it exists (a
measuring tool, not a dependency); a peer run that does not finish within --peer-timeout seconds is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.io.trajectory import write_atomic  # noqa: E402
from pseudo_rgbd.paths import MODELS_DIR, data_dir  # noqa: E402

PY = sys.executable
CLI = [PY, "-m", "pseudo_rgbd"]
PEER = ROOT.parent / "shared" / "peers" / "orbslam3" / "run.sh"


def sh(cmd: list, log: Path, timeout: float | None = None) -> int:
    """Run cmd (output to log); 124 after timeout seconds, when its whole process group is killed."""
    print("$ " + " ".join(map(str, cmd)), flush=True)
    with open(log, "a") as f:
        p = subprocess.Popen([str(c) for c in cmd], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT,
                             start_new_session=True)
        try:
            return p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            return 124


def rows(a) -> list[dict]:
    d = data_dir()
    s7 = d / "7scenes-redkitchen"
    k07 = d / "kitti-odometry" / "sequences" / "07"
    hh = a.out / "data" / "handheld0"
    return [
        dict(name="7scenes", input=s7, model=a.no7, args=[], peer=["--dataset", "7scenes", "--path", s7],
             rgbd=True, goal="1000/1000 tracked, ATE <= 0.08 m; adapted <= 0.06 m"),
        dict(name="kitti07", input=k07, model=a.nokitti, args=["--frames", "0:160"],
             peer=["--dataset", "kitti", "--path", d / "kitti-odometry", "--seq", "07", "--max-frames", "160",
                   "--paced"], rgbd=False, goal="160/160 tracked, ATE <= 1.0 m; adapted <= ORB-SLAM3 mono"),
        dict(name="kitti07-own", input=k07, model=MODELS_DIR / "kitti", args=["--frames", "0:160"], peer=None,
             rgbd=False, adapt=False, goal="ATE below ORB-SLAM3 mono (kitti07 row)"),
        dict(name="handheld", input=hh, model=a.general, args=[], synth=hh,
             peer=["--dataset", "tum", "--path", hh, "--calib", hh / "cam.yaml"], rgbd=True,
             goal="all tracked, rotation RPE <= 0.2 deg/frame, ATE <= 0.02 m"),
    ]


def evaluate(run_dir: Path, gt: Path, align: str) -> dict:
    js = run_dir / "ate.json"
    js.unlink(missing_ok=True)
    rc = subprocess.call(CLI + ["eval", "ate", "--ref", str(gt), "--est", str(run_dir / "trajectory.tum"), "--align",
                                align, "--rpe", "--json", str(js)], cwd=ROOT, stdout=subprocess.DEVNULL)
    if rc != 0 or not js.is_file():
        return {"error": f"eval ate exit code {rc}"}
    a = json.loads(js.read_text())
    r = json.loads((run_dir / "run.json").read_text())
    return {"tracked": r["tracked"], "frames": r["frames"], "ate": a["rmse"], "rpe_rot": a["rpe"]["rot"]["rmse"],
            "fps": r["fps"], "adapt_s": (r.get("adapt") or {}).get("wall_s"), "model": r["model"]}


def ours(row: dict, a, adapt: float, k: int) -> dict | None:
    """Run k of a row: the defaults, or with test-time adaptation (repeats k > 0 reuse run 0's adapted model)."""
    tag = f"{row['name']}-adapt{adapt:g}" if adapt else row["name"]
    run_dir = a.out / "runs" / f"{tag}-{k}"
    model = row["model"]
    extra = []
    if adapt and k == 0:
        extra = ["--adapt", f"{adapt:g}"]
    elif adapt:
        model = a.out / "runs" / f"{tag}-0" / "adapted_model"
    done = (run_dir / "ate.json").is_file() and (run_dir / "run.json").is_file()
    if done and not adapt:  # another model asked for than the one that made the finished run: run again
        done = json.loads((run_dir / "run.json").read_text()).get("model") == str(model)
    if done and adapt and k == 0:
        rec = json.loads((run_dir / "run.json").read_text()).get("adapt") or {}
        done = rec.get("init") == str(Path(row["model"]).resolve())
    if a.force or not done:
        cmd = CLI + ["run", row["input"], "--model", model, *row["args"], *extra, "--out", run_dir, "--no-dense",
                     "--rerun", "off", "--no-progress"]
        rc = sh(cmd, a.out / "logs" / f"{tag}-{k}.log")
        if rc != 0:
            return {"error": f"run exit code {rc}"}
    return evaluate(run_dir, run_dir / "groundtruth.tum", "sim3")


def peer(row: dict, a, mode: str, k: int) -> dict | None:
    if not PEER.is_file() or a.no_peer or row.get("peer") is None:
        return None
    run_dir = a.out / "peer" / f"{row['name']}-{mode}-{k}"
    summ = run_dir / "summary.json"
    if a.force or not summ.is_file():
        rc = sh(["bash", PEER, "--mode", mode, *row["peer"], "--out", run_dir],
                a.out / "logs" / f"peer-{row['name']}-{mode}-{k}.log", timeout=a.peer_timeout)
        if rc == 124:
            return {"error": f"did not finish in {a.peer_timeout:g} s"}
        if not summ.is_file():
            return {"error": f"exit code {rc}"}
    s = json.loads(summ.read_text())
    ape = json.loads((run_dir / "ape.json").read_text()) if (run_dir / "ape.json").is_file() else {}
    seg = ape.get("est_largest_seg") or ape.get("est") or {}
    out = {"tracked": s["tracked_ok"], "frames": s["frames"], "ate": seg.get("rmse"), "fps": s.get("fps_loop"),
           "segments": ape.get("segments", 1)}
    if ape.get("segment_sizes_ok"):
        out["largest_map"] = max(ape["segment_sizes_ok"].values())
    return out


def fmt(r: dict | None) -> str:
    if r is None:
        return "–"
    if "error" in r:
        return r["error"]
    s = f"{r['tracked']}/{r['frames']}"
    if r.get("largest_map") is not None and r.get("segments", 1) > 1:
        s += f" ({r['segments']} maps, largest {r['largest_map']})"
    if r.get("ate") is not None:
        s += f", {r['ate']:.4f} m"
        if r.get("n", 1) > 1 and r.get("ate_range"):
            s += f" ({r['ate_range'][0]:.4f}–{r['ate_range'][1]:.4f}, {r['n']} runs)"
    if r.get("rpe_rot") is not None:
        s += f", {r['rpe_rot']:.3f} deg/fr"
    if r.get("fps"):
        s += f", {r['fps']:.1f} fps"
    return s


def spread(rs: list) -> dict | None:
    """The median of each number over the repeats, with its range (key_range) and the fewest tracked frames."""
    ok = [r for r in rs if r is not None and "error" not in r]
    if not ok:
        return next((r for r in rs if r is not None), None)  # every repeat failed: say how
    rs = ok
    out = dict(rs[0])
    for key in ("ate", "rpe_rot", "fps"):
        vals = [r[key] for r in rs if r.get(key) is not None]
        if vals:
            out[key] = sorted(vals)[len(vals) // 2]
            out[key + "_range"] = [min(vals), max(vals)]
    out["tracked"] = min(r["tracked"] for r in rs)
    out["n"] = len(rs)
    return out


def _say_what_it_saw(model_json: Path) -> None:
    """Write the leave-7-Scenes-out model's trained_on / never_saw (as models/general's) into its model.json."""
    m = json.loads(model_json.read_text())
    m["trained_on"] = ("KITTI 07 frames 0-159 (self-supervised, plus the depth models/kitti predicts for them); "
                       "generated rooms (seeds 11-18), handheld fast-rotation paths (21-26) and streets (31-36) with "
                       "their exact depth; from the models/synthetic weights (rendered rooms only)")
    m["never_saw"] = ("any 7-Scenes frame (its KITTI teacher, models/kitti, was fine-tuned from the models/7scenes "
                      "weights, which trained on 7-Scenes 0-799: no 7-Scenes image reaches this model, only that "
                      "teacher's KITTI depth); every generated seed below 10; no sensor depth or pose of a real image")
    write_atomic(model_json, json.dumps(m, indent=2) + "\n")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "cross_domain")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--adapt", type=float, default=10.0, help="test-time adaptation minutes (0: skip)")
    ap.add_argument("--runs", type=int, default=1, help="repeats of every run (median and range reported)")
    ap.add_argument("--no7", type=Path, default=None,
                    help="a model that never saw 7-Scenes (default: runs/no7scenes-export, the leave-7-Scenes-out "
                         "model of configs/train/no7scenes.yaml, see --train; else models/synthetic)")
    ap.add_argument("--nokitti", type=Path, default=None,
                    help="a model that never saw KITTI (default: models/general, trained leave-KITTI-out)")
    ap.add_argument("--train", action="store_true",
                    help="first train (or resume) the leave-7-Scenes-out model into runs/no7scenes-export")
    ap.add_argument("--general", type=Path, default=None,
                    help="the model for the handheld row (default: the one `run` picks for a video)")
    ap.add_argument("--no-peer", action="store_true", help="skip ORB-SLAM3")
    ap.add_argument("--peer-timeout", type=float, default=600.0)
    ap.add_argument("--force", action="store_true", help="re-run finished runs")
    a = ap.parse_args()
    general = MODELS_DIR / ("general" if (MODELS_DIR / "general" / "model.json").is_file() else "7scenes")
    no7 = ROOT / "runs" / "no7scenes-export"
    if a.train:
        rc = subprocess.call(CLI + ["train", "--config", ROOT / "configs" / "train" / "no7scenes.yaml",
                                    "--export", no7], cwd=ROOT)
        if rc != 0:
            print(f"training the leave-7-Scenes-out model failed (exit code {rc})", file=sys.stderr)
            return rc
        _say_what_it_saw(no7 / "model.json")
    a.general = a.general or general
    a.nokitti = a.nokitti or general
    if a.no7 is None:
        a.no7 = no7 if (no7 / "model.json").is_file() else MODELS_DIR / "synthetic"
        print(f"7-Scenes row: {a.no7}" + ("" if a.no7 == no7 else " (no leave-7-Scenes-out model yet: --train)"))
    for sub in ("runs", "peer", "logs", "data"):
        (a.out / sub).mkdir(parents=True, exist_ok=True)
    a.out = a.out.resolve()
    res_path = a.out / "results.json"
    results = json.loads(res_path.read_text()) if res_path.is_file() else {}  # --only keeps the other rows
    for row in rows(a):
        if a.only and row["name"] not in a.only:
            continue
        if row.get("synth") and not (row["synth"] / "groundtruth.txt").is_file():
            sh(CLI + ["synth", "handheld", "--out", row["synth"], "--frames", "300", "--size", "640x480", "--seed", "0",
                      "--format", "tum"], a.out / "logs" / "synth.log")
        t0 = time.time()
        res = {"goal": row["goal"], "model": str(row["model"])}
        res["default"] = spread([ours(row, a, 0.0, k) for k in range(a.runs)])
        if a.adapt and row.get("adapt", True):
            res["adapted"] = spread([ours(row, a, a.adapt, k) for k in range(a.runs)])
        for mode in ("mono", "rgbd") if row.get("rgbd") else ("mono",):
            runs = [peer(row, a, mode, k) for k in range(a.runs)]
            res[f"orbslam3_{mode}"] = spread(runs)
        res["wall_s"] = round(time.time() - t0, 1)
        results[row["name"]] = res
        res_path.write_text(json.dumps(results, indent=1, default=str) + "\n")
    lines = ["| row | model | goal | pseudo-rgbd (defaults) | after --adapt | ORB-SLAM3 mono | ORB-SLAM3 RGB-D |",
             "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        lines.append(f"| {name} | {Path(r['model']).name} | {r['goal']} | {fmt(r.get('default'))} | "
                     f"{fmt(r.get('adapted'))} | {fmt(r.get('orbslam3_mono'))} | {fmt(r.get('orbslam3_rgbd'))} |")
    table = "\n".join(lines) + "\n"
    (a.out / "table.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
