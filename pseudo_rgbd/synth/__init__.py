"""Deterministic synthetic sequences with exact ground truth (RGB, z-depth, poses, moving masks).

    seq = generate("room", 300)            # lazy: frame i is rendered when read
    f = seq[0]                             # FrameData: image, depth (m), pose_gt (T_wc)
    seq.moving_mask(0), seq.gt_poses(), seq.camera

Scenes ('room': ~6x5x3 m furnished room, handheld closed loop at 30 fps; 'handheld': the same room filmed
by a person standing still and panning / tilting / rolling the camera fast, ~1.7 deg per frame with a few cm of
hand motion; 'street': two-lane street circuit with facades and parked cars, driving at 1 m/frame at 10 fps)
depend only on
(kind, seed, moving_objects); the camera path on (kind, n_frames, seed). World frame z up;
camera OpenCV (x right, y down, z forward). Default intrinsics: fx = fy = 0.78125 * width
(250 px at 320x240), principal point cx = width/2, cy = height/2, no distortion.
"""

from __future__ import annotations

import math

import numpy as np

from ..camera import Camera
from ..errors import SequenceError
from ..io.frame import FrameData, Sequence
from .paths import handheld_path, room_path, street_path
from .render import Renderer, RenderResult
from .scene import Scene, build_scene

KINDS = ("room", "handheld", "street")
SCENE_OF_KIND = {"room": "room", "handheld": "room", "street": "street"}  # path kind -> scene kind
FOCAL_PER_WIDTH = 0.78125  # default fx = fy = FOCAL_PER_WIDTH * width


def default_camera(width: int, height: int, fps: float, fx: float | None = None) -> Camera:
    """Pinhole camera of the synthetic sequences: fx = fy (default 0.78125*width), c = (w/2, h/2)."""
    f = float(fx) if fx is not None else FOCAL_PER_WIDTH * width
    return Camera(f, f, width / 2.0, height / 2.0, int(width), int(height), fps=fps)


class SynthSequence(Sequence):
    """A rendered-on-demand synthetic sequence (a pseudo_rgbd Sequence) with exact ground truth."""

    def __init__(self, scene: Scene, poses: np.ndarray, camera: Camera, kind: str | None = None) -> None:
        super().__init__()
        self.scene = scene
        self.kind = kind or scene.kind  # the path kind (KINDS); scene.kind is the scene it films
        self.seed = scene.seed
        self.fps = scene.fps
        self.camera = camera
        self._poses = np.asarray(poses, np.float64)
        self.path = f"synth:{self.kind}:seed={scene.seed}:moving={len(scene.moving)}"
        self._renderer: Renderer | None = None
        self._cache: tuple[int, RenderResult] | None = None

    def __getstate__(self) -> dict:  # Open3D scenes do not pickle (DataLoader workers): rebuild lazily
        d = dict(self.__dict__)
        d["_renderer"] = None
        d["_cache"] = None
        return d

    @property
    def n_moving(self) -> int:
        return len(self.scene.moving)

    def _num_frames(self) -> int:
        return len(self._poses)

    def render(self, i: int) -> RenderResult:
        """Full render of source frame i (image, depth, static depth, moving mask, object ids, normals)."""
        if not 0 <= i < len(self._poses):
            raise IndexError(f"frame {i} out of range 0..{len(self._poses) - 1}")
        if self._cache is not None and self._cache[0] == i:
            return self._cache[1]
        if self._renderer is None:
            self._renderer = Renderer(self.scene, self.camera)
        res = self._renderer.render(self._poses[i], self.timestamp(i))
        self._cache = (i, res)
        return res

    def timestamp(self, i: int) -> float:
        """Seconds of source frame i (i / fps)."""
        return i / self.fps

    def _load(self, i: int) -> FrameData:
        r = self.render(i)
        return FrameData(index=i, timestamp=self.timestamp(i), image=r.image, depth=r.depth,
                         pose_gt=self._poses[i].copy())

    def moving_mask(self, i: int) -> np.ndarray:
        """(H,W) bool mask of moving-object pixels of source frame i (all False without moving objects)."""
        return self.render(i).moving_mask

    def gt_poses(self) -> np.ndarray:
        """(N,4,4) T_wc of the selected frames."""
        return self._poses[list(self.indices)].copy()


def generate(kind: str, n_frames: int, width: int = 320, height: int = 240, seed: int = 0,
             moving_objects: int = 0, fx: float | None = None) -> SynthSequence:
    """A synthetic sequence of ``n_frames`` frames of ``kind`` ('room' | 'handheld' | 'street') at width x height.

    fx: focal length in pixels (fx = fy), default 0.78125 * width.
    """
    if kind not in KINDS:
        raise SequenceError(f"synthetic scene kind '{kind}': expected one of {', '.join(KINDS)}")
    if n_frames < 1:
        raise SequenceError(f"synthetic sequence: n_frames = {n_frames}, expected >= 1")
    if not (8 <= width <= 4096 and 8 <= height <= 4096):
        raise SequenceError(f"synthetic sequence: size {width}x{height}, expected 8x8 to 4096x4096")
    if fx is not None and not (fx > 0 and math.isfinite(fx)):
        raise SequenceError(f"synthetic sequence: fx = {fx}, expected a positive focal length in pixels")
    if moving_objects < 0:
        raise SequenceError(f"synthetic sequence: moving_objects = {moving_objects}, expected >= 0")
    scene = build_scene(SCENE_OF_KIND[kind], seed, moving_objects)
    camera = default_camera(width, height, scene.fps, fx)
    if kind == "room":
        poses = room_path(n_frames, seed)
    elif kind == "handheld":
        poses = handheld_path(n_frames, seed)
    else:
        poses = street_path(n_frames, seed, scene.curve, scene.fps)
    return SynthSequence(scene, poses, camera, kind)


from .writer import write_sequence, write_tum_folder, write_video  # noqa: E402

__all__ = ["generate", "SynthSequence", "RenderResult", "default_camera", "write_tum_folder", "write_video",
           "write_sequence"]
