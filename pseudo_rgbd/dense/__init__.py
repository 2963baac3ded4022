"""Dense map: TSDF fusion of keyframes (Open3D VoxelBlockGrid), async worker, mesh comparison."""

from .mesh_compare import (  # noqa: F401
    MeshComparison,
    MeshError,
    MeshEvaluation,
    compare_meshes,
    completeness,
    evaluate_mesh,
    fraction_within,
    load_mesh,
    surface_distance,
)
from .tsdf import DenseConfig, MeshData, TSDFMap, consistency_mask, save_geometry  # noqa: F401
from .worker import DenseResult, DenseWorker  # noqa: F401
