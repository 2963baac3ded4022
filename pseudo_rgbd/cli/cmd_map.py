"""`pseudo-rgbd map export`: a run folder as a COLMAP text model, nerfstudio transforms.json or a PLY."""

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
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def export(args) -> int:
    from ..io.export import export_run

    s = export_run(args.run_dir, args.format, args.out)
    print(f"{args.format}: {', '.join(f'{k} {v}' for k, v in s.items())}")
    return 0
