"""pseudo-rgbd: monocular video -> camera trajectory and dense 3D map.

Pose convention everywhere: camera-to-world ``T_wc`` as a 4x4 float64 matrix in
metres (or the network's units for pseudo-RGBD runs). Conversions to other
conventions happen only at the GTSAM / Open3D / Rerun boundaries.
"""

__version__ = "0.1.0"
