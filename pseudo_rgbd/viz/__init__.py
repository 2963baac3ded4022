"""Rerun live view / recording of a run."""

from .blueprint import default_blueprint  # noqa: F401
from .rerun_logger import MODES, RerunLogger  # noqa: F401
