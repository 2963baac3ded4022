"""`pseudo-rgbd map info|export`: what a run folder's map holds; the map as a COLMAP text model, nerfstudio
transforms.json or a PLY."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("map", help="export a run's map (COLMAP, nerfstudio, PLY)",
                              description="Work with the map a run wrote (its --out folder).")
    sub = p.add_subparsers(dest="map_command", metavar="WHAT")
    e = sub.add_parser("export", help="export a run folder's keyframes and map points",
                       description="Export the keyframes (poses from keyframes.tum, images re-read from the run's "
                                   "input) and the map points of a `pseudo-rgbd run` folder: --format colmap writes "
                                   "OUT/sparse/0/{cameras,images,points3D}.txt + OUT/images/, nerfstudio "
                                   "OUT/transforms.json + OUT/images/ + OUT/points.ply, ply the coloured map points.")
    e.add_argument("run_dir", help="the --out folder of `pseudo-rgbd run` (run.json, keyframes.tum, map_points.ply)")
    e.add_argument("--format", choices=("colmap", "nerfstudio", "ply"), required=True, help="what to write")
    e.add_argument("--out", required=True, help="output folder")
    e.set_defaults(func=export)
    i = sub.add_parser("info", help="what a run folder's map holds",
                       description="Frames, keyframes, map points, their extent, path length, loops and map segments "
                                   "of a `pseudo-rgbd run` folder, and what built it (camera, model, depth).")
    i.add_argument("run_dir", help="the --out folder of `pseudo-rgbd run`")
    i.set_defaults(func=info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def info(args) -> int:
    import numpy as np

    from ..io.export import load_run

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
    from ..io.export import export_run

    s = export_run(args.run_dir, args.format, args.out)
    print(f"{args.format}: {', '.join(f'{k} {v}' for k, v in s.items())}")
    return 0
