#!/usr/bin/env python
"""Benchmark of the Pseudo-RGBD SLAM goals (issue 4): runs `pseudo-rgbd run` then `pseudo-rgbd eval ate`
and prints accuracy and speed numbers. Usage: .venv/bin/python tools/bench_slam.py [--out DIR] [--only NAME ...]

Cases: 7scenes-sensor (1000 frames, sensor depth, ATE SE(3) <= 0.03 m, >= 15 fps; -color: with
configs/calib/7scenes-color.yaml, the colour camera's focal length and registered depth), synth-room / synth-street
(sensor depth, ATE <= 1% of the path), kitti07-net (frames 0-159 with models/kitti: ATE Sim(3) <= 1.0 m,
>= 10 fps), 7scenes-net[-color] (models/7scenes: ATE Sim(3) <= 0.08 m). Cases needing a missing model are skipped.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.paths import MODELS_DIR, data_dir  # noqa: E402

PY = sys.executable


def sh(cmd: list[str]) -> int:
    print("$ " + " ".join(cmd), flush=True)
    return subprocess.call(cmd, cwd=ROOT)


def cases(out: Path) -> list[dict]:
    d = data_dir()
    s7 = str(d / "7scenes-redkitchen")
    k07 = str(d / "kitti-odometry" / "sequences" / "07")
    color = ["--calib", str(ROOT / "configs/calib/7scenes-color.yaml")]  # colour camera fx 525, depth registered
    return [
        dict(name="7scenes-sensor", input=s7, args=["--depth", "sensor"], align="se3", goal_ate=0.03, goal_fps=15),
        dict(name="7scenes-sensor-color", input=s7, args=["--depth", "sensor", *color], align="se3", goal_ate=0.03,
             goal_fps=15),
        dict(name="synth-room", synth=("room", 300), args=["--depth", "sensor"], align="se3", goal_rel=0.01),
        dict(name="synth-street", synth=("street", 150), args=["--depth", "sensor", "--preset", "driving"], align="se3", goal_rel=0.01),
        dict(name="kitti07-net", input=k07, args=["--frames", "0:160", "--model", str(MODELS_DIR / "kitti")],
             align="sim3", goal_ate=1.0, goal_fps=10, model=MODELS_DIR / "kitti", gt="kitti"),
        dict(name="7scenes-net", input=s7, args=["--model", str(MODELS_DIR / "7scenes")], align="sim3",
             goal_ate=0.08, goal_fps=15, model=MODELS_DIR / "7scenes"),
        dict(name="7scenes-net-color", input=s7, args=["--model", str(MODELS_DIR / "7scenes"), *color], align="sim3",
             goal_ate=0.08, goal_fps=15, model=MODELS_DIR / "7scenes"),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_slam")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--dense", action="store_true", help="also build the dense TSDF map (default: --no-dense, "
                    "so the numbers are those of the SLAM core)")
    a = ap.parse_args()
    rows = []
    for c in cases(a.out):
        if a.only and c["name"] not in a.only:
            continue
        if "model" in c and not (c["model"] / "model.json").is_file():
            print(f"[{c['name']}] skipped: {c['model']} not found")
            rows.append((c["name"], "skipped (no model)"))
            continue
        od = a.out / c["name"]
        if "synth" in c:
            kind, n = c["synth"]
            src = a.out / f"data-{kind}-{n}"
            if not (src / "rgb.txt").is_file():
                sh([PY, "-m", "pseudo_rgbd.cli.main", "synth", kind, "--out", str(src), "--frames", str(n),
                    "--format", "tum"])
            inp = str(src)
        else:
            inp = c["input"]
        rc = sh([PY, "-m", "pseudo_rgbd.cli.main", "run", inp, "--out", str(od), "--no-progress", *c["args"],
                 *([] if a.dense else ["--no-dense"]), "--rerun", "off"])
        if rc != 0:
            rows.append((c["name"], f"run failed rc={rc}"))
            continue
        info = json.loads((od / "run.json").read_text())
        ref = od / "groundtruth.tum"
        ate = None
        if ref.is_file():
            sh([PY, "-m", "pseudo_rgbd.cli.main", "eval", "ate", "--ref", str(ref), "--est", str(od / "trajectory.tum"),
                "--align", c["align"], "--json", str(od / "ate.json")])
            try:
                aj = json.loads((od / "ate.json").read_text())
                ate = aj.get("rmse", aj.get("ape", {}).get("rmse") if isinstance(aj.get("ape"), dict) else None)
            except (OSError, json.JSONDecodeError):
                ate = None
        t = info["timing_ms"]
        base = t["depth"] + t["features"]
        ovh = 1000 * info["wall_s"] / max(info["frames"], 1) / base if base > 0 else float("nan")
        from pseudo_rgbd.io.trajectory import read_tum

        path = read_tum(ref).path_length() if ref.is_file() else float("nan")
        msg = (f"frames {info['frames']} tracked {info['tracked']} lost {len(info['lost_frames'])} kf {info['keyframes']} "
               f"fps {info['fps']:.1f} overhead {ovh:.2f} ATE({c['align']}) "
               + (f"{ate:.4f} m ({100 * ate / path:.2f}% of {path:.1f} m)" if ate is not None else "n/a"))
        goals = []
        if "goal_ate" in c and ate is not None:
            goals.append(f"ATE<={c['goal_ate']}: {'OK' if ate <= c['goal_ate'] else 'MISS'}")
        if "goal_rel" in c and ate is not None:
            goals.append(f"ATE<=1%: {'OK' if ate <= c['goal_rel'] * path else 'MISS'}")
        if "goal_fps" in c:
            goals.append(f"fps>={c['goal_fps']}: {'OK' if info['fps'] >= c['goal_fps'] else 'MISS'}")
        rows.append((c["name"], msg + ("  [" + ", ".join(goals) + "]" if goals else "")))
        print(f"[{c['name']}] timing ms/frame: " + " ".join(f"{k} {v:.1f}" for k, v in t.items()))
    print("\n=== SLAM benchmark ===")
    for n, m in rows:
        print(f"{n:16s} {m}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
