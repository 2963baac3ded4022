"""`pseudo-rgbd map info|export`: what a run folder's or a saved map's (`run --save-map`) map holds; the map as a
COLMAP text model, nerfstudio transforms.json or a PLY (run folders), or every session's trajectory (saved maps)."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("map", help="export a run's map (COLMAP, nerfstudio, PLY)",
                              description="Work with the map a run wrote (its --out folder) or saved (--save-map).")
    sub = p.add_subparsers(dest="map_command", metavar="WHAT")
    e = sub.add_parser("export", help="export a run folder's keyframes and map points",
                       description="Export the keyframes (poses from keyframes.tum, images re-read from the run's "
                                   "input) and the map points of a `pseudo-rgbd run` folder: --format colmap writes "
                                   "OUT/sparse/0/{cameras,images,points3D}.txt + OUT/images/, nerfstudio "
                                   "OUT/transforms.json + OUT/images/ + OUT/points.ply, ply the coloured map points. "
                                   "From a saved map (--save-map DIR): colmap and nerfstudio as well (the keyframes "
                                   "of every session, images re-read from each session's input, named SS_NNNNNN.jpg "
                                   "when there are several), --format tum writes OUT/trajectory.tum (every "
                                   "session's frames at the map's current poses, sessions in order) and "
                                   "OUT/keyframes.tum; --format ply its map points.")
    e.add_argument("run_dir", help="the --out folder of `pseudo-rgbd run` (run.json, keyframes.tum, map_points.ply), "
                                   "or a saved map (map.json)")
    e.add_argument("--format", choices=("colmap", "nerfstudio", "ply", "tum"), required=True, help="what to write")
    e.add_argument("--out", required=True, help="output folder")
    e.set_defaults(func=export)
    i = sub.add_parser("info", help="what a run folder's or a saved map holds",
                       description="Frames, keyframes, map points, their extent, path length, loops and map segments "
                                   "of a `pseudo-rgbd run` folder or a saved map (and its sessions), and what built "
                                   "it (camera, model, depth).")
    i.add_argument("run_dir", help="the --out folder of `pseudo-rgbd run`, or a map saved with --save-map")
    i.set_defaults(func=info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _is_saved_map(d) -> bool:
    from pathlib import Path

    from ..slam.map_io import MANIFEST

    return (Path(d) / MANIFEST).is_file()


def _saved_map_info(d) -> int:
    import numpy as np

    from ..slam.map_io import load_map

    s = load_map(d)
    man, m = s.manifest, s.map
    good = m.points.good_ids()
    P = m.points.pos[good]
    span = P.max(0) - P.min(0) if len(P) else np.zeros(3)
    units = "m" if man.get("depth") == "sensor" else "map units (the network's scale)"
    c = man["camera"]
    print(f"{d}: saved map (format version {man['format_version']}), {man['keyframes']} keyframes "
          f"({man['keyframes_culled']} culled kept for their frames' poses), {man['map_points']} map points, "
          f"{len(man['segments'])} segment(s), {man['loop_edges']} loop edge(s)")
    print(f"map points span {' x '.join(f'{v:.2f}' for v in span)} {units}")
    print(f"camera {c['width']}x{c['height']} (tracking resolution) fx {c['fx']:.2f} fy {c['fy']:.2f} cx {c['cx']:.2f} "
          f"cy {c['cy']:.2f}; vocabulary {man['vocabulary']['file']}; depth {man.get('depth')}, model "
          f"{(man.get('model') or {}).get('path')}")
    for j, ss in enumerate(man["sessions"]):
        n_kf = sum(1 for k in m.good_keyframes() if k.session == j)
        print(f"session {j}: {ss.get('input')} frames {ss.get('frames') or 'all'} ({ss['tracked']}/"
              f"{ss['frames_recorded']} tracked, {n_kf} keyframes{', localisation only' if ss.get('localize') else ''})"
              f", depth {ss.get('depth')}, {ss.get('date')}")
    return 0


def _saved_map_export(d, fmt: str, out) -> dict:
    from pathlib import Path

    import numpy as np

    from ..errors import ConfigError
    from ..io.export import export_run
    from ..io.ply import write_ply
    from ..io.trajectory import Trajectory, write_tum
    from ..slam.map_io import load_map, session_poses

    s = load_map(d)
    m = s.map
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "ply":
        good = m.points.good_ids()
        write_ply(out / "map_points.ply", m.points.pos[good], m.points.color[good])
        return {"points": len(good)}
    if fmt in ("colmap", "nerfstudio"):
        return export_run(_saved_map_as_run(d, s), fmt, out)
    if fmt != "tum":
        raise ConfigError(f"--format {fmt}: expected colmap, nerfstudio, ply or tum")
    poses = [session_poses(m, x) for x in s.sessions]
    stamps = [np.asarray(x.stamp, np.float64) for x in s.sessions]
    traj = Trajectory(np.concatenate(stamps) if stamps else np.zeros(0),
                      np.concatenate(poses) if poses else np.zeros((0, 4, 4)))
    write_tum(out / "trajectory.tum", traj)
    kfs = sorted(m.good_keyframes(), key=lambda k: (k.session, k.id))
    write_tum(out / "keyframes.tum", Trajectory(np.array([k.timestamp for k in kfs]),
                                                np.array([k.T_wc for k in kfs]).reshape(-1, 4, 4)))
    return {"sessions": len(s.sessions), "frames": len(traj), "keyframes": len(kfs)}


def _saved_map_as_run(d, s):
    """A saved map as an export's RunFolder: its good keyframes (by session), points, every session's input to read
    the keyframe images again, and the native camera of the first session's input."""
    from pathlib import Path

    import numpy as np

    from ..errors import SequenceError
    from ..io.export import RunFolder
    from ..io.sequences import open_sequence
    from ..io.trajectory import Trajectory

    m = s.map
    kfs = sorted(m.good_keyframes(), key=lambda k: (k.session, k.id))
    inputs = [{"input": x.get("input"), "frame_selection": x.get("frames"), "calib": x.get("calib"),
               "live": x.get("live", False)} for x in s.manifest.get("sessions", [])]
    if not kfs or not inputs or not inputs[0]["input"]:
        raise SequenceError(f"{d}: no keyframes or no session input to read the keyframe images from")
    camera = open_sequence(inputs[0]["input"], inputs[0]["frame_selection"], inputs[0]["calib"]).camera
    good = m.points.good_ids()
    keyframes = Trajectory(np.array([k.timestamp for k in kfs]), np.array([k.T_wc for k in kfs]).reshape(-1, 4, 4))
    return RunFolder(Path(d), camera, keyframes, m.points.pos[good], m.points.color[good], s.manifest, inputs,
                     np.array([k.session for k in kfs], np.int64))


def info(args) -> int:
    import numpy as np

    from ..io.export import load_run

    if _is_saved_map(args.run_dir):
        return _saved_map_info(args.run_dir)

    run = load_run(args.run_dir)
    d, c = run.info, run.camera
    path = run.keyframes.path_length()
    units = "m" if d.get("depth") == "sensor" else "map units (the network's scale)"
    lo, hi = (run.points.min(0), run.points.max(0)) if len(run.points) else (np.zeros(3), np.zeros(3))
    print(f"{run.path}: {d.get('frames')} frames ({d.get('tracked')} tracked), {len(run.keyframes)} keyframes, "
          f"{len(run.points)} map points, {d.get('loops', 0)} loops, {d.get('stats', {}).get('segments', 1)} segment(s)")
    print(f"keyframe path {path:.3f} {units}; map points span {' x '.join(f'{v:.2f}' for v in hi - lo)} {units}")
    print(f"camera {c.width}x{c.height} fx {c.fx:.2f} fy {c.fy:.2f} cx {c.cx:.2f} cy {c.cy:.2f}; depth "
          f"{d.get('depth')}, model {d.get('model')}; input {d.get('input')}")
    return 0


def export(args) -> int:
    from ..errors import ConfigError
    from ..io.export import export_run

    if _is_saved_map(args.run_dir):
        s = _saved_map_export(args.run_dir, args.format, args.out)
    elif args.format == "tum":
        raise ConfigError(f"--format tum: exports a saved map's sessions (run --save-map); {args.run_dir} is a run "
                          "folder, whose trajectory.tum is already there")
    else:
        s = export_run(args.run_dir, args.format, args.out)
    print(f"{args.format}: {', '.join(f'{k} {v}' for k, v in s.items())}")
    return 0
