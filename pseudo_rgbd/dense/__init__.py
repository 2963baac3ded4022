"""Dense map: TSDF fusion of keyframes (Open3D VoxelBlockGrid) and its async worker (mesh comparison: eval/mesh.py)."""

from .tsdf import DenseConfig, MeshData, TSDFMap, consistency_mask, save_geometry  # noqa: F401
from .worker import DenseResult, DenseWorker  # noqa: F401
