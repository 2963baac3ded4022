"""Camera trajectories of the synthetic sequences (T_wc, OpenCV camera: x right, y down, z forward).

World frame of the scenes: z up, metres. Poses are pure functions of (kind, n_frames, seed) (and
the scene built from the same seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROOM_STEP = 0.03  # target camera travel per frame in the room (m), at 30 fps ~ 0.9 m/s
ROOM_MAX_LAP = 7.2  # longest loop (m) that fits the room inside the moving objects' track
ROOM_MIN_RADII = (0.8, 0.56)  # smallest loop ellipse (m), keeps clear of the centre pillar
STREET_SPEED = 10.0  # m/s; at 10 fps 1 m per frame, as KITTI
STREET_LANE = 1.75  # lateral offset of the camera lane right of the road centre (m)
STREET_CAM_HEIGHT = 1.65  # m, as the KITTI camera
HANDHELD_FPS = 30.0  # the handheld scenario films the room at 30 fps
HANDHELD_RADIUS = 1.0  # m from the room centre (clear of the pillar, inside the moving objects' track)
HANDHELD_SWEEP_DEG = (40.0, 16.0, 12.0)  # yaw / pitch / roll sweep amplitudes (deg); ~1.7 deg per frame
HANDHELD_SWEEP_HZ = (0.23, 0.41, 0.33)  # ... and their frequencies (Hz): pan up to ~58 deg/s, all up to ~76 deg/s
HANDHELD_SHAKE_M = (0.05, 0.04, 0.025)  # x / y / z translation amplitudes (m): a few cm/s of hand motion
HANDHELD_SHAKE_HZ = (0.11, 0.17, 0.23)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def camera_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R_wc of an OpenCV camera in the z-up world.

    yaw: heading of the optical axis around world z (0 = looking along +x, radians);
    pitch: positive looks up; roll: around the optical axis.
    """
    f = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # camera z
    down = np.array([0.0, 0.0, -1.0])  # camera y
    right = np.cross(down, f)  # camera x = y cross z
    R_level = np.stack([right, down, f], axis=1)
    return R_level @ rot_x(pitch) @ rot_z(roll)


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _ellipse_perimeter(a: float, b: float) -> float:
    """Ramanujan's approximation."""
    h = ((a - b) / (a + b)) ** 2
    return float(np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h))))


def room_path(n_frames: int, seed: int) -> np.ndarray:
    """(n,4,4) handheld-like closed loop in the room: an ellipse with wobble, around the centre.

    Yaw follows the walking direction plus +-60 deg sweeps; pitch +-10 deg and roll +-5 deg
    wobble; ~ROOM_STEP m per frame (more laps for long sequences). Every term is periodic in the
    frame index with period n_frames, so frame n would equal frame 0 (the loop closes).
    """
    rng = np.random.default_rng([seed, 2])
    n = int(n_frames)
    laps = max(1, int(round(n * ROOM_STEP / ROOM_MAX_LAP)))
    a0 = rng.uniform(1.2, 1.35)
    b0 = a0 * rng.uniform(0.68, 0.72)
    scale = np.clip(n * ROOM_STEP / laps / _ellipse_perimeter(a0, b0), ROOM_MIN_RADII[0] / a0, 1.0)
    a, b = a0 * scale, b0 * scale
    ph = rng.uniform(0, 2 * np.pi, 6)
    direction = 1.0 if rng.uniform() < 0.5 else -1.0
    s = direction * 2 * np.pi * laps * np.arange(n) / n + ph[0]  # loop parameter
    wob = 0.05 * np.sin(5 * s + ph[1])  # radial wobble (m)
    x = (a + wob) * np.cos(s)
    y = (b + wob) * np.sin(s)
    z = 1.45 + 0.08 * np.sin(3 * s + ph[2])
    heading = np.arctan2(direction * b * np.cos(s), -direction * a * np.sin(s))
    yaw = heading + np.deg2rad(60.0) * np.sin(2 * s + ph[3])
    pitch = np.deg2rad(-4.0 + 10.0 * np.sin(3 * s + ph[4]))
    roll = np.deg2rad(5.0 * np.sin(4 * s + ph[5]))
    return np.stack([_pose(camera_rotation(yaw[i], pitch[i], roll[i]), [x[i], y[i], z[i]]) for i in range(n)])


def handheld_path(n_frames: int, seed: int) -> np.ndarray:
    """(n,4,4) handheld fast-rotation path in the room: a person standing HANDHELD_RADIUS m from the centre
    pans, tilts and rolls the camera fast (sinusoidal sweeps, ~1.7 deg per frame at 30 fps, up to ~76 deg/s)
    while the hand drifts by a few cm (a few cm/s): nearly rotation-only motion, hard for monocular SLAM.
    """
    rng = np.random.default_rng([seed, 7])
    n = int(n_frames)
    t = np.arange(n) / HANDHELD_FPS
    az = rng.uniform(0, 2 * np.pi)  # where the person stands
    centre = np.array([HANDHELD_RADIUS * np.cos(az), HANDHELD_RADIUS * np.sin(az), 1.45])
    heading = az + np.pi + rng.uniform(-0.6, 0.6)  # looking across the room, past the pillar
    ph = rng.uniform(0, 2 * np.pi, 6)
    ang = [np.deg2rad(a) * np.sin(2 * np.pi * f * t + p) for a, f, p in zip(HANDHELD_SWEEP_DEG, HANDHELD_SWEEP_HZ, ph)]
    yaw, pitch, roll = heading + ang[0], np.deg2rad(-5.0) + ang[1], ang[2]
    shake = np.stack([a * np.sin(2 * np.pi * f * t + p)
                      for a, f, p in zip(HANDHELD_SHAKE_M, HANDHELD_SHAKE_HZ, ph[3:])], axis=1)
    pos = centre + shake
    return np.stack([_pose(camera_rotation(yaw[i], pitch[i], roll[i]), pos[i]) for i in range(n)])


@dataclass(frozen=True)
class ClosedCurve:
    """A closed planar road centreline in the z=0 plane, parametrised by arc length s (m).

    Sampled densely as a perturbed ellipse; ``position(s)`` and ``tangent(s)`` interpolate
    (s is taken modulo the length).
    """

    xy: np.ndarray  # (K,2) samples, the last equal to the first
    s: np.ndarray  # (K,) cumulative arc length

    @staticmethod
    def road(seed: int, samples: int = 4000) -> "ClosedCurve":
        rng = np.random.default_rng([seed, 5])
        A, B = rng.uniform(240, 280), rng.uniform(160, 185)
        amp, ph = rng.uniform(0.02, 0.04), rng.uniform(0, 2 * np.pi)
        th = np.linspace(0, 2 * np.pi, samples + 1)
        r = 1.0 + amp * np.sin(3 * th + ph)
        xy = np.stack([A * r * np.cos(th), B * r * np.sin(th)], 1)
        xy[-1] = xy[0]
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        return ClosedCurve(xy=xy, s=np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def position(self, s: np.ndarray) -> np.ndarray:
        """(N,3) points at arc lengths s (z = 0)."""
        s = np.mod(np.atleast_1d(np.asarray(s, np.float64)), self.length)
        return np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1]),
                         np.zeros_like(s)], 1)

    def tangent(self, s: np.ndarray) -> np.ndarray:
        """(N,3) unit tangents (direction of increasing s)."""
        s = np.atleast_1d(np.asarray(s, np.float64))
        d = self.position(s + 0.5) - self.position(s - 0.5)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def right(self, s: np.ndarray) -> np.ndarray:
        """(N,3) unit vectors to the right of the driving direction (tangent x up)."""
        t = self.tangent(s)
        return np.stack([t[:, 1], -t[:, 0], np.zeros(len(t))], 1)


def street_start(seed: int, curve: ClosedCurve) -> float:
    """Arc length (m) where the street camera starts."""
    return float(np.random.default_rng([seed, 6]).uniform(0, curve.length))


def street_path(n_frames: int, seed: int, curve: ClosedCurve, fps: float) -> np.ndarray:
    """(n,4,4) driving path: right lane of the road at STREET_SPEED, camera 1.65 m high.

    Small smooth pitch/roll/yaw vibrations (< 1 deg) on top of the road heading.
    """
    rng = np.random.default_rng([seed, 2])
    n = int(n_frames)
    t = np.arange(n) / fps
    s = street_start(seed, curve) + STREET_SPEED * t
    pos = curve.position(s) + STREET_LANE * curve.right(s)
    tan = curve.tangent(s)
    ph = rng.uniform(0, 2 * np.pi, 4)
    pos[:, 2] = STREET_CAM_HEIGHT + 0.02 * np.sin(2.1 * t + ph[0])
    yaw = np.arctan2(tan[:, 1], tan[:, 0]) + np.deg2rad(0.6 * np.sin(0.7 * t + ph[1]))
    pitch = np.deg2rad(-1.0 + 0.4 * np.sin(1.3 * t + ph[2]))
    roll = np.deg2rad(0.4 * np.sin(0.9 * t + ph[3]))
    return np.stack([_pose(camera_rotation(yaw[i], pitch[i], roll[i]), pos[i]) for i in range(n)])
