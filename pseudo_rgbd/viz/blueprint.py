"""Default Rerun layout: 3D view | (image, depth, plots), and the entity paths the logger writes."""

from __future__ import annotations

# Entity paths written by RerunLogger (one place, so tests and the blueprint agree).
WORLD = "world"
CAMERA = "world/camera"  # Transform3D world-from-camera, per frame
IMAGE = "world/camera/image"  # Pinhole + JPEG EncodedImage
DEPTH = "world/camera/image/depth"  # DepthImage (float16, meter=1.0)
KEYPOINTS = "world/camera/image/keypoints"  # Points2D of tracked keypoints
TRAJECTORY = "world/trajectory"  # LineStrips3D of camera centres
KEYFRAMES = "world/keyframes"  # Points3D of keyframe centres
MAP_POINTS = "world/map_points"  # Points3D of the sparse map
LOOPS = "world/loops"  # LineStrips3D of loop-closure edges
MESH = "world/mesh"  # Mesh3D of the dense map
PLOTS = "plots"  # Scalars under plots/<name>


def default_blueprint():
    """rerun.blueprint.Blueprint with a large 3D view beside image, depth and time-series plots."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=WORLD, name="3D"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=IMAGE, contents=["$origin", "$origin/keypoints"], name="image"),
                rrb.Spatial2DView(origin=IMAGE, contents=["$origin/depth"], name="depth"),
                rrb.TimeSeriesView(origin=PLOTS, name="plots"),
            ),
            column_shares=[2, 1],
        ),
        collapse_panels=True,
    )
