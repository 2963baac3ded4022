"""Dense map: TSDF fusion of keyframes (Open3D VoxelBlockGrid), async worker, mesh comparison."""

from .mesh_compare import MeshComparison, compare_meshes, completeness, fraction_within, surface_distance  # noqa: F401
from .tsdf import DenseConfig, MeshData, TSDFMap, consistency_mask, save_geometry  # noqa: F401
from .worker import DenseResult, DenseWorker  # noqa: F401
