"""Errors raised for bad user input. The CLI prints them as one line, no traceback."""


class PseudoRGBDError(Exception):
    """Base class of every user-facing error of pseudo-rgbd."""


class CalibrationError(PseudoRGBDError):
    """A calibration file is missing, unreadable, or has a missing/invalid field."""

    def __init__(self, path, field: str | None, expected: str):
        where = f"{path}" + (f": field '{field}'" if field else "")
        super().__init__(f"calibration {where}: expected {expected}")
        self.path, self.field, self.expected = path, field, expected


class SequenceError(PseudoRGBDError):
    """An input sequence (video, folder, dataset) cannot be read."""


class TrajectoryError(PseudoRGBDError):
    """A trajectory file cannot be parsed."""


class ModelError(PseudoRGBDError):
    """A model folder or checkpoint is missing or does not fit the input."""


class ConfigError(PseudoRGBDError):
    """A config file or key=value override is invalid."""


class RunError(PseudoRGBDError):
    """A part of a running SLAM (local mapping, loop closing, the dense map, the viewer) failed; the run stopped
    and wrote what it had."""


def error_line(e: BaseException) -> str:
    """One line describing an exception: a pseudo-rgbd error's message, else 'Type: first line'."""
    if isinstance(e, PseudoRGBDError):
        return str(e)
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__
