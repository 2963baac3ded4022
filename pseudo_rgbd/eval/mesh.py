"""Compare an estimated mesh with a reference mesh by point-to-surface distances (metres).

accuracy: fraction of the estimated mesh's vertices within ``dist`` of the reference surface;
completeness: fraction of points sampled uniformly (by area) on the reference surface within
``dist`` of the estimated surface. Distances use Open3D's RaycastingScene.compute_distance
on the triangles of the other mesh.

``evaluate_mesh`` first brings the estimated mesh into the reference frame with the similarity that
aligns the estimated trajectory onto the reference trajectory (``pseudo_rgbd.eval.ate``: association
by timestamp, Umeyama on positions; se3 for metric runs, sim3 when the run's scale is arbitrary, e.g.
network depth in model units), then compares.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PseudoRGBDError


class MeshError(PseudoRGBDError):
    """A mesh file is missing, unreadable or has no triangles."""


def load_mesh(path: str | Path, what: str = "mesh"):
    """Legacy Open3D triangle mesh from a .ply/.obj/... file; raises MeshError if missing or without triangles."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise MeshError(f"{what} {p}: file not found (expected a triangle mesh, e.g. a run's mesh.ply)")
    mesh = o3d.io.read_triangle_mesh(str(p))
    if len(mesh.triangles) == 0:
        raise MeshError(f"{what} {p}: expected a triangle mesh with at least one triangle, got "
                        f"{len(mesh.vertices)} vertices and 0 triangles")
    return mesh


def _arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(vertices float64 (N,3), triangles int64 (M,3)) of a legacy o3d mesh, MeshData or .ply path."""
    if isinstance(mesh, (str, Path)):
        import open3d as o3d

        mesh = o3d.io.read_triangle_mesh(str(mesh))
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64)


def _transform(v: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    if T is None:
        return v
    T = np.asarray(T, dtype=np.float64)
    return v @ T[:3, :3].T + T[:3, 3]


def surface_distance(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) of points (N,3) to the surface of the triangle mesh (vertices, triangles)."""
    import open3d as o3d

    if len(triangles) == 0:
        return np.full(len(points), np.inf)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(triangles, np.uint32)),
    )
    q = o3d.core.Tensor(np.ascontiguousarray(points, np.float32).reshape(-1, 3))
    return scene.compute_distance(q).numpy().astype(np.float64)


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n points (n,3) uniformly distributed by area on the triangle mesh (deterministic for a seed)."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if len(triangles) == 0 or area.sum() <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    return w0[:, None] * a[idx] + w1[:, None] * b[idx] + w2[:, None] * c[idx]


def fraction_within(mesh_est, mesh_ref, dist: float = 0.03, T_ref_est: np.ndarray | None = None) -> float:
    """Fraction of mesh_est's vertices within ``dist`` metres of mesh_ref's surface (accuracy).

    T_ref_est: optional 4x4 (may carry a scale, e.g. from umeyama(..., with_scale=True)) mapping
    mesh_est into mesh_ref's frame.
    """
    ve, _ = _arrays(mesh_est)
    vr, tr = _arrays(mesh_ref)
    if len(ve) == 0:
        return 0.0
    d = surface_distance(_transform(ve, T_ref_est), vr, tr)
    return float(np.mean(d <= dist))


def completeness(mesh_est, mesh_ref, dist: float = 0.03, T_ref_est: np.ndarray | None = None,
                 n_samples: int = 100_000) -> float:
    """Fraction of points sampled on mesh_ref's surface within ``dist`` metres of mesh_est's surface."""
    ve, te = _arrays(mesh_est)
    vr, tr = _arrays(mesh_ref)
    pts = sample_surface(vr, tr, n_samples)
    if len(pts) == 0:
        return 0.0
    d = surface_distance(pts, _transform(ve, T_ref_est), te)
    return float(np.mean(d <= dist))


@dataclass
class MeshComparison:
    """Accuracy/completeness at ``dist`` and distance statistics (metres)."""

    dist: float
    accuracy: float  # fraction of estimated vertices within dist of the reference
    completeness: float  # fraction of reference surface samples within dist of the estimate
    accuracy_mean: float  # mean estimated-vertex-to-reference distance
    accuracy_median: float
    completeness_mean: float  # mean reference-sample-to-estimate distance
    completeness_median: float
    n_est_vertices: int
    n_ref_samples: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def compare_meshes(mesh_est, mesh_ref, dist: float = 0.03, T_ref_est: np.ndarray | None = None,
                   n_samples: int = 100_000) -> MeshComparison:
    """Both directions of the point-to-surface comparison, for reporting."""
    ve, te = _arrays(mesh_est)
    vr, tr = _arrays(mesh_ref)
    ve = _transform(ve, T_ref_est)
    d_acc = surface_distance(ve, vr, tr) if len(ve) else np.zeros(0)
    pts = sample_surface(vr, tr, n_samples)
    d_comp = surface_distance(pts, ve, te) if len(pts) else np.zeros(0)

    def _mean(x):
        return float(np.mean(x)) if len(x) else float("nan")

    return MeshComparison(
        dist=dist,
        accuracy=float(np.mean(d_acc <= dist)) if len(d_acc) else 0.0,
        completeness=float(np.mean(d_comp <= dist)) if len(d_comp) else 0.0,
        accuracy_mean=_mean(d_acc),
        accuracy_median=float(np.median(d_acc)) if len(d_acc) else float("nan"),
        completeness_mean=_mean(d_comp),
        completeness_median=float(np.median(d_comp)) if len(d_comp) else float("nan"),
        n_est_vertices=len(ve),
        n_ref_samples=len(pts),
    )


@dataclass
class MeshEvaluation:
    """``evaluate_mesh`` result: the comparison in the reference frame and the alignment used.

    transform: 4x4 similarity x_ref = S x_est applied to the estimated mesh (scale in the 3x3 block);
    ate_*: the trajectory error after that alignment (metres), None without trajectories.
    """

    comparison: MeshComparison
    align: str
    transform: np.ndarray
    scale: float
    pairs: int | None = None
    ate_rmse: float | None = None
    ate_median: float | None = None
    ate_max: float | None = None

    def as_dict(self) -> dict:
        d = {"align": self.align, "scale": self.scale, "pairs": self.pairs, "ate_rmse": self.ate_rmse,
             "ate_median": self.ate_median, "ate_max": self.ate_max,
             "transform": np.asarray(self.transform).tolist()}
        d.update(self.comparison.as_dict())
        return d


def evaluate_mesh(mesh_ref, mesh_est, ref_traj=None, est_traj=None, align: str = "se3", dist: float = 0.03,
                  max_diff: float = 0.01, n_samples: int = 100_000) -> MeshEvaluation:
    """Align mesh_est into mesh_ref's frame by the trajectory alignment, then ``compare_meshes``.

    ref_traj / est_traj: ``Trajectory`` (T_wc) of the reference (e.g. ground truth) and of the run that
    produced mesh_est, both or neither; align: se3 | sim3 | scale | none (as ``eval.ate``). Without
    trajectories the meshes are compared as they are (align must then be 'none' or is reported so).
    """
    from ..errors import TrajectoryError
    from .ate import ALIGNMENTS, ate

    if align not in ALIGNMENTS:
        raise TrajectoryError(f"--align '{align}': expected one of {', '.join(ALIGNMENTS)}")
    if (ref_traj is None) != (est_traj is None):
        raise TrajectoryError("mesh alignment needs both the reference and the estimated trajectory (or neither)")
    if not dist > 0:
        raise MeshError(f"--dist {dist}: expected a positive distance in metres")
    S, scale, extra = np.eye(4), 1.0, {}
    if ref_traj is not None and align != "none":
        r = ate(ref_traj, est_traj, align=align, max_diff=max_diff)
        S, scale = np.asarray(r["transform"], dtype=np.float64), float(r["scale"])
        extra = dict(pairs=int(r["pairs"]), ate_rmse=float(r["rmse"]), ate_median=float(r["median"]),
                     ate_max=float(r["max"]))
    elif ref_traj is None:
        align = "none"
    cmp = compare_meshes(mesh_est, mesh_ref, dist=dist, T_ref_est=S, n_samples=n_samples)
    return MeshEvaluation(cmp, align, S, scale, **extra)


__all__ = ["surface_distance", "sample_surface", "fraction_within", "completeness", "load_mesh", "MeshError",
           "MeshComparison", "compare_meshes", "MeshEvaluation", "evaluate_mesh"]
