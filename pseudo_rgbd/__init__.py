"""pseudo-rgbd: monocular video -> camera trajectory and dense 3D map.

Pose convention everywhere: camera-to-world ``T_wc`` as a 4x4 float64 matrix in
metres (or the network's units for pseudo-RGBD runs). Conversions to other
conventions happen only at the GTSAM / Open3D / Rerun boundaries.
"""

__version__ = "0.1.0"

# The public API, imported on first use (``import pseudo_rgbd`` stays light): see pseudo_rgbd/api.py and the README.
_API = {"Slam": "api", "TrackedPose": "api", "default_model_dir": "api", "load_settings": "settings",
        "open_sequence": "io.sequences", "load_model": "learning.onnx_model", "load_calibration": "camera.calib",
        "Camera": "camera"}
__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module 'pseudo_rgbd' has no attribute {name!r}")
