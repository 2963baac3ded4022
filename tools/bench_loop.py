#!/usr/bin/env python
"""Benchmark of the loop-closing / relocalisation goals (issue 5). Usage:
    .venv/bin/python tools/bench_loop.py [--out DIR] [--only CASE ...] [--list]

Every case is one `pseudo-rgbd run` (subprocess, --no-dense --rerun off); perturbed cases run the same
command in-process on a PerturbedSequence (pseudo_rgbd/io/perturb.py) through `tools/bench_loop.py
--exec-run SPEC -- RUN-ARGS` (open_sequence is wrapped, so the outputs are those of `pseudo-rgbd run`,
plus frames.json: index and timestamp of every processed frame, in trajectory.tum order).

Cases and goals:
- 7s-loop / 7s-noloop: 7-Scenes redkitchen, models/7scenes, with / without loop closing:
  loops >= 1 and ATE Sim(3) (loop) < ATE Sim(3) (no loop).
- room-loop / room-noloop: synthetic room (ROOM_FRAMES frames, seed ROOM_SEED) with models/synthetic and
  the demo's settings (--preset synthetic):
  loops >= 1 and end-to-start drift (no loop) / drift (loop) >= 5. End-to-start drift: the whole
  estimate is Sim(3)-aligned to the GT (Umeyama on all positions); E = inv(P_first) P_last (aligned
  estimate), G = inv(Q_first) Q_last (GT); drift = |translation of inv(G) E| in metres (rotation
  angle of inv(G) E reported too).
- kitti07 (frames 0:160, models/kitti) and street (synthetic street, sensor depth,
  --preset driving): loops == 0.
- 7s-black / 7s-freeze / 7s-drop: 7-Scenes, models/7scenes, with black:400:430, freeze:400:430,
  drop:400:500. Recovery = processed frames with index >= STOP (the first unperturbed frame) before the
  first one from which tracking holds for RECOVERY_HOLD frames (0 when it resumes at STOP and holds);
  goal <= 10, tracking resumed by relocalisation or never lost (resumed_by: the last of run.json stats
  relocalized_frames / segment_starts from START to that frame; "new map segment" misses the goal), and
  ATE Sim(3) over the tracked frames (not in lost_frames) <= 0.10 m.
--set KEY=VALUE ... adds `run --set` overrides to every case (SECTION.KEY of docs/CONFIG.md).
Prints a table and writes OUT/summary.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.paths import MODELS_DIR, data_dir  # noqa: E402

PY = sys.executable
ROOM_FRAMES = 360  # synthetic room: frames (one lap, returns to the start)
ROOM_SEED = 3  # synthetic room: seed (!= 0, the seed the tests use)
STREET_FRAMES = 300  # synthetic street: frames (no revisit)
STREET_SEED = 1
RECOVERY_GOAL = 10  # frames after the perturbation until tracking is back (issue 5)
RECOVERY_HOLD = 5  # ... and holds for this many frames (a relocalisation lost again at once is no recovery)
ROBUST_ATE_GOAL = 0.10  # m, ATE Sim(3) on tracked frames of the perturbed runs (issue 5)
DRIFT_GOAL = 5.0  # drift(no loop) / drift(loop) (issue 5)


def sh(cmd: list[str], log: Path) -> int:
    print("$ " + " ".join(cmd), flush=True)
    with open(log, "w") as f:
        return subprocess.call(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)


def cases(out: Path) -> list[dict]:
    d = data_dir()
    s7 = str(d / "7scenes-redkitchen")
    k07 = str(d / "kitti-odometry" / "sequences" / "07")
    m7 = ["--model", str(MODELS_DIR / "7scenes")]
    room = dict(kind="room", n=ROOM_FRAMES, seed=ROOM_SEED)
    street = dict(kind="street", n=STREET_FRAMES, seed=STREET_SEED)
    return [
        dict(name="7s-loop", input=s7, args=m7, group="7s"),
        dict(name="7s-noloop", input=s7, args=m7 + ["--no-loop"], group="7s"),
        dict(name="room-loop", synth=room, args=["--model", str(MODELS_DIR / "synthetic"), "--preset",
             "synthetic"], group="room"),
        dict(name="room-noloop", synth=room, args=["--model", str(MODELS_DIR / "synthetic"), "--no-loop",
             "--preset", "synthetic"], group="room"),
        dict(name="kitti07", input=k07, args=["--frames", "0:160", "--model", str(MODELS_DIR / "kitti")],
             group="false"),
        dict(name="street", synth=street, args=["--depth", "sensor", "--preset", "driving"], group="false"),
        dict(name="7s-black", input=s7, args=m7, perturb="black:400:430", group="robust"),
        dict(name="7s-freeze", input=s7, args=m7, perturb="freeze:400:430", group="robust"),
        dict(name="7s-drop", input=s7, args=m7, perturb="drop:400:500", group="robust"),
    ]


def with_overrides(case: dict, overrides: list[str]) -> dict:
    """The case with ``overrides`` (KEY=VALUE) appended to its `--set` list (or a new `--set`)."""
    if not overrides:
        return case
    args = list(case["args"])
    if "--set" in args:
        i = args.index("--set") + 1
        while i < len(args) and not args[i].startswith("--"):
            i += 1
        args[i:i] = overrides
    else:
        args += ["--set", *overrides]
    return {**case, "args": args}


# ----------------------------------------------------------------------------- in-process perturbed run


def exec_run(spec: str, run_args: list[str]) -> int:
    """`pseudo-rgbd run RUN_ARGS` on the input wrapped by PerturbedSequence(spec); writes frames.json."""
    import pseudo_rgbd.io.sequences as sequences
    from pseudo_rgbd.cli.main import main
    from pseudo_rgbd.io.perturb import PerturbedSequence, parse_perturbation

    perts = [parse_perturbation(s) for s in spec.split(",")]
    opened = sequences.open_sequence
    seen: list[tuple[int, float]] = []

    class Recording(PerturbedSequence):
        def __iter__(self):
            for fd in super().__iter__():
                seen.append((int(fd.index), float(fd.timestamp)))
                yield fd

    def open_perturbed(path, frames=None, calib=None):
        return Recording(opened(path, frames, calib), perts)

    sequences.open_sequence = open_perturbed
    rc = main(["run", *run_args])
    out = Path(run_args[run_args.index("--out") + 1])
    (out / "frames.json").write_text(json.dumps({"perturbations": [str(p) for p in perts],
                                                 "index": [i for i, _ in seen],
                                                 "timestamp": [t for _, t in seen]}) + "\n")
    return rc


# ----------------------------------------------------------------------------- metrics


def _ate(ref, est, align="sim3") -> dict:
    from pseudo_rgbd.eval.ate import ate

    r = ate(ref, est, align=align)
    return {"rmse": r["rmse"], "pairs": r["pairs"], "scale": r["scale"], "transform": r["transform"]}


def end_to_start_drift(ref, est) -> dict:
    """Error of the relative pose first -> last after Sim(3) alignment of the whole estimate (module doc)."""
    from pseudo_rgbd.eval.ate import associate, rotation_angle_stack
    from pseudo_rgbd.geometry.transforms import inv_T

    i_ref, i_est = associate(ref, est, 0.01)
    a = _ate(ref, est, "sim3")
    S, s = a["transform"], a["scale"]  # x_ref ~= S x_est, S = [s R | t]
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = S[:3, :3] / s, S[:3, 3]
    P = est.poses[i_est].copy()
    P[:, :3, 3] *= s
    Pa = A @ P  # aligned estimate (metric, in the GT frame)
    Q = ref.poses[i_ref]
    E = inv_T(Pa[0]) @ Pa[-1]
    G = inv_T(Q[0]) @ Q[-1]
    D = inv_T(G) @ E
    path = float(np.linalg.norm(np.diff(Q[:, :3, 3], axis=0), axis=1).sum())
    return {"drift_m": float(np.linalg.norm(D[:3, 3])),
            "drift_deg": float(np.degrees(rotation_angle_stack(D[None, :3, :3])[0])),
            "gt_first_last_m": float(np.linalg.norm(G[:3, 3])), "path_m": path, "ate_sim3": a["rmse"]}


def recovery(run: dict, frames: dict, start: int, stop: int, hold: int | None = None) -> dict:
    """Processed frames from the end of the perturbation (index >= stop) until the first one from which
    tracking holds for ``hold`` frames (RECOVERY_HOLD; fewer at the end of the run), and how tracking resumed:
    "never lost" (no lost frame from start on), "relocalisation" or "new map segment" (the last of run.json
    stats relocalized_frames / segment_starts between start and that frame). A relocalisation that is lost
    again within ``hold`` frames is no recovery."""
    hold = RECOVERY_HOLD if hold is None else hold
    lost = set(run["lost_frames"])
    after = [i for i in frames["index"] if i >= stop]
    n, first = None, None  # None: never recovered
    for k, i in enumerate(after):
        if not any(j in lost for j in after[k:k + hold]):
            n, first = k, i
            break
    lost_after = sorted(i for i in lost if i >= stop)
    st = run.get("stats", {})
    end = first if first is not None else np.inf
    events = sorted([(i, "relocalisation") for i in st.get("relocalized_frames", []) if start <= i <= end]
                    + [(i, "new map segment") for i in st.get("segment_starts", []) if start <= i <= end])
    if not any(start <= i <= end for i in lost):
        how = "never lost"
    elif first is None:
        how = None
    else:
        how = events[-1][1] if events else "tracking"  # "tracking": lost frames, then tracked without either
    return {"recovery_frames": n, "resumed_by": how, "lost_total": len(lost), "lost_after_stop": len(lost_after),
            "lost_first": min(lost) if lost else None, "lost_last": max(lost) if lost else None}


def tracked_ate(od: Path, run: dict, frames: dict | None) -> dict | None:
    """ATE Sim(3) of the frames not in lost_frames (rows of trajectory.tum follow frames.json)."""
    from pseudo_rgbd.io.trajectory import Trajectory, read_tum

    gtf = od / "groundtruth.tum"
    if not gtf.is_file():
        return None
    ref, est = read_tum(gtf), read_tum(od / "trajectory.tum")
    lost = set(run["lost_frames"])
    if frames is not None and len(frames["index"]) == len(est):
        keep = np.array([i not in lost for i in frames["index"]])
    else:  # 7-Scenes-like stamps index / 30 s
        keep = np.array([int(round(t * 30.0)) not in lost for t in est.stamps])
    sub = Trajectory(est.stamps[keep], est.poses[keep])
    return {"all": _ate(ref, est)["rmse"], "tracked": _ate(ref, sub)["rmse"], "tracked_pairs": int(keep.sum())}


# ----------------------------------------------------------------------------- main


def run_case(c: dict, out: Path, force: bool) -> dict:
    od = out / c["name"]
    if "synth" in c:
        s = c["synth"]
        src = out / f"data-{s['kind']}-{s['n']}-s{s['seed']}"
        if not (src / "rgb.txt").is_file():
            sh([PY, "-m", "pseudo_rgbd.cli.main", "synth", s["kind"], "--out", str(src), "--frames", str(s["n"]),
                "--seed", str(s["seed"]), "--format", "tum"], out / f"{src.name}.log")
        inp = str(src)
    else:
        inp = c["input"]
    args = [inp, *c["args"], "--out", str(od), "--no-dense", "--rerun", "off", "--no-progress"]
    t0 = time.time()
    if force or not (od / "run.json").is_file():
        od.mkdir(parents=True, exist_ok=True)
        if "perturb" in c:
            cmd = [PY, str(Path(__file__).resolve()), "--exec-run", c["perturb"], "--", *args]
        else:
            cmd = [PY, "-m", "pseudo_rgbd.cli.main", "run", *args]
        rc = sh(cmd, out / f"{c['name']}.log")
        if rc != 0:
            return {"name": c["name"], "error": f"run failed rc={rc} (see {out / (c['name'] + '.log')})"}
    else:  # an earlier run's outputs (possibly of older code): say so, never pass them off as new
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime((od / "run.json").stat().st_mtime))
        print(f"[{c['name']}] reusing {od / 'run.json'} written {when} (--force reruns it)", flush=True)
    run = json.loads((od / "run.json").read_text())
    r = {"name": c["name"], "group": c["group"], "frames": run["frames"], "lost": len(run["lost_frames"]),
         "loops": run["loops"], "relocalizations": run["relocalizations"], "segments": run["stats"].get("segments"),
         "loop_events": run["stats"].get("loop_events", []), "wall_s": run["wall_s"],
         "bench_wall_s": round(time.time() - t0, 1)}
    frames = json.loads((od / "frames.json").read_text()) if (od / "frames.json").is_file() else None
    if (od / "groundtruth.tum").is_file():
        from pseudo_rgbd.io.trajectory import read_tum

        ref, est = read_tum(od / "groundtruth.tum"), read_tum(od / "trajectory.tum")
        r["ate_sim3"] = _ate(ref, est)["rmse"]
        if c["group"] == "room":
            r.update(end_to_start_drift(ref, est))
    if "perturb" in c:
        start, stop = (int(v) for v in c["perturb"].split(":")[1:3])
        r["perturb"] = c["perturb"]
        r.update(recovery(run, frames or {"index": []}, start, stop))
        ta = tracked_ate(od, run, frames)
        if ta:
            r["ate_tracked_sim3"] = ta["tracked"]
    return r


def judge(rows: dict[str, dict]) -> list[str]:
    """Goal lines (MET / MISS / n/a) from the measured rows."""
    lines = []
    a, b = rows.get("7s-loop"), rows.get("7s-noloop")
    if a and "loops" in a:
        ok = a["loops"] >= 1 and b is not None and "ate_sim3" in b and a["ate_sim3"] < b["ate_sim3"]
        lines.append(f"7-Scenes loop: loops {a['loops']}, ATE sim3 {a.get('ate_sim3', float('nan')):.4f} m vs "
                     f"--no-loop {b.get('ate_sim3', float('nan')) if b else float('nan'):.4f} m -> "
                     f"{'MET' if ok else 'MISS'}")
    a, b = rows.get("room-loop"), rows.get("room-noloop")
    if a and b and "drift_m" in a and "drift_m" in b:
        ratio = b["drift_m"] / max(a["drift_m"], 1e-12)
        ok = a["loops"] >= 1 and ratio >= DRIFT_GOAL
        lines.append(f"room: loops {a['loops']}, drift {a['drift_m']:.4f} m vs --no-loop {b['drift_m']:.4f} m "
                     f"(x{ratio:.2f}, goal x{DRIFT_GOAL:g}) -> {'MET' if ok else 'MISS'}")
    for n in ("kitti07", "street"):
        a = rows.get(n)
        if a and "loops" in a:
            lines.append(f"{n}: loops {a['loops']} (goal 0) -> {'MET' if a['loops'] == 0 else 'MISS'}")
    for n in ("7s-black", "7s-freeze", "7s-drop"):
        a = rows.get(n)
        if a and "recovery_frames" in a:
            rec = a["recovery_frames"]
            by_reloc = a.get("resumed_by") in ("never lost", "relocalisation")
            ok = (rec is not None and rec <= RECOVERY_GOAL and by_reloc
                  and a.get("ate_tracked_sim3", np.inf) <= ROBUST_ATE_GOAL)
            lines.append(f"{n} ({a['perturb']}): recovery {rec} frames after the perturbation by "
                         f"{a.get('resumed_by')}, lost {a['lost_total']}"
                         f" (after stop {a['lost_after_stop']}), relocs {a['relocalizations']}, segments "
                         f"{a['segments']}, ATE tracked sim3 {a.get('ate_tracked_sim3', float('nan')):.4f} m -> "
                         f"{'MET' if ok else 'MISS'}")
    return lines


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--exec-run":
        rest = sys.argv[3:]
        return exec_run(sys.argv[2], rest[1:] if rest and rest[0] == "--" else rest)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_loop")
    ap.add_argument("--only", nargs="*", default=None, help="case names (default: all, one after the other)")
    ap.add_argument("--force", action="store_true", help="rerun cases whose run.json exists")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("--set", nargs="+", action="extend", default=[], metavar="KEY=VALUE",
                    help="extra `run --set` overrides for every case (added to a case's own), e.g. loop.consistency=3")
    a = ap.parse_args()
    all_cases = [with_overrides(c, a.set) for c in cases(a.out)]
    if a.list:
        for c in all_cases:
            print(c["name"], c.get("perturb", ""), " ".join(c["args"]))
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    sj = a.out / "summary.json"
    rows: dict[str, dict] = {}
    for c in all_cases:
        if a.only and c["name"] not in a.only:
            if (a.out / c["name"] / "run.json").is_file():  # measured earlier: re-read, do not rerun
                rows[c["name"]] = run_case(c, a.out, False)
            continue
        rows[c["name"]] = run_case(c, a.out, a.force)
    order = [c["name"] for c in all_cases if c["name"] in rows]
    print("\n=== loop closing / relocalisation benchmark ===")
    print(f"{'case':12s} {'frames':>6s} {'lost':>5s} {'loops':>5s} {'reloc':>5s} {'seg':>3s} {'ATEsim3':>8s} "
          f"{'drift':>8s} {'recov':>5s} {'ATEtrk':>8s}")
    for n in order:
        r = rows[n]
        if "error" in r:
            print(f"{n:12s} {r['error']}")
            continue

        def f(k, fmt="{:8.4f}"):
            v = r.get(k)
            return fmt.format(v) if isinstance(v, (int, float)) else f"{'-':>8s}"

        print(f"{n:12s} {r['frames']:6d} {r['lost']:5d} {r['loops']:5d} {r['relocalizations']:5d} "
              f"{r['segments']!s:>3s} {f('ate_sim3')} {f('drift_m')} {f('recovery_frames', '{:5d}')[-5:]:>5s} "
              f"{f('ate_tracked_sim3')}")
    goals = judge(rows)
    print("\n" + "\n".join(goals))
    sj.write_text(json.dumps({"cases": [rows[n] for n in order], "goals": goals}, indent=2, default=float) + "\n")
    print(f"\nwrote {sj}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
