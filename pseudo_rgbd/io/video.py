"""Video writer helper around cv2.VideoWriter.

OpenCV 5's FFmpeg writer (mp4v/MJPG) silently drops the last column/row of a frame with an odd
width/height (a 65x48 frame comes back 64x48). ``write_video`` therefore makes the size even
itself, by default by padding one replicated column/row on the right/bottom, so no pixel is lost
and the intrinsics (cx, cy) of the frame are unchanged; ``even="crop"`` drops it instead.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import SequenceError

FOURCC_BY_EXT = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".mkv": "mp4v", ".avi": "MJPG"}


def even_size(width: int, height: int, even: str = "pad") -> tuple[int, int]:
    """The (width, height) ``write_video`` writes for frames of (width, height)."""
    if even == "pad":
        return width + width % 2, height + height % 2
    if even == "crop":
        return width - width % 2, height - height % 2
    raise ValueError(f"even must be 'pad' or 'crop', got {even!r}")


def _to_bgr_even(frame: np.ndarray, even: str) -> np.ndarray:
    import cv2

    f = np.asarray(frame)
    if f.dtype != np.uint8:
        raise ValueError(f"write_video: frames must be uint8, got {f.dtype}")
    if f.ndim == 2:
        f = np.repeat(f[:, :, None], 3, axis=2)
    elif f.ndim != 3 or f.shape[2] not in (3, 4):
        raise ValueError(f"write_video: frames must be HxW, HxWx3 or HxWx4, got shape {f.shape}")
    f = np.ascontiguousarray(f[:, :, :3][:, :, ::-1])  # RGB -> BGR
    h, w = f.shape[:2]
    if even == "pad":
        if w % 2 or h % 2:
            f = cv2.copyMakeBorder(f, 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE)
    else:
        f = np.ascontiguousarray(f[: h - h % 2, : w - w % 2])
    return f


def write_video(path: str | Path, frames_rgb: Iterable[np.ndarray], fps: float, even: str = "pad",
                fourcc: str | None = None) -> int:
    """Write RGB uint8 frames (HxWx3, or HxW grey) to a video file; returns the number written.

    All frames must have the size of the first. The codec follows the extension (mp4/mov/mkv: mp4v,
    avi: MJPG) unless ``fourcc`` is given. Odd sizes are made even (see the module docstring).
    Raises SequenceError when the writer cannot be opened.
    """
    import cv2

    path = Path(path)
    even_size(2, 2, even)  # validates `even`
    code = fourcc or FOURCC_BY_EXT.get(path.suffix.lower())
    if code is None:
        raise SequenceError(f"{path}: unknown video extension (expected one of {', '.join(FOURCC_BY_EXT)})")
    writer = None
    size = None
    n = 0
    try:
        for frame in frames_rgb:
            shape = np.shape(frame)[:2]
            if size is None:
                size = shape
                h, w = shape
                ew, eh = even_size(w, h, even)
                path.parent.mkdir(parents=True, exist_ok=True)
                writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), float(fps), (ew, eh))
                if not writer.isOpened():
                    raise SequenceError(f"{path}: cannot open a video writer (codec {code}, {ew}x{eh} at {fps} fps)")
            elif shape != size:
                raise ValueError(f"write_video: frame {n} is {shape[1]}x{shape[0]}, "
                                 f"first frame was {size[1]}x{size[0]}")
            writer.write(_to_bgr_even(frame, even))
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n
