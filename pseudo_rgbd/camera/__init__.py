"""Pinhole camera model and calibration readers."""

from .camera import Camera  # noqa: F401
