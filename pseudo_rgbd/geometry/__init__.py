"""Rigid-body helpers in numpy (float64). Poses are 4x4 camera-to-world T_wc."""

from .transforms import (  # noqa: F401
    inv_T,
    make_T,
    quat_to_rot,
    rot_to_quat,
    so3_exp,
    so3_log,
    rotation_angle,
    umeyama,
    apply_T,
)
