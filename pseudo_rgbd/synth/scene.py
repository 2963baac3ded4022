"""Synthetic 3D scenes (triangle meshes + materials), fully determined by (kind, seed, moving_objects).

World frame: z up, metres, floor/road at z = 0. Static objects are stored in world coordinates;
independently moving objects in their own frame with a ``motion`` giving T_wo(t) (t in seconds).
Textures of moving objects are attached to the object (computed in its frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .paths import STREET_LANE, ClosedCurve, rot_z, street_start
from .textures import Material, flat_material, make_material

ROOM_HEIGHT = 3.0
ROAD_HALF_WIDTH = 5.5  # kerb at +-5.5 m from the road centre
SIDEWALK_WIDTH = 3.0
PARKED_OFFSET = 4.4  # lateral position of parked cars' centres (m)


# ----------------------------------------------------------------------------- meshes

@dataclass
class Mesh:
    """Triangle mesh: vertices (V,3) float64 metres, triangles (F,3) int64."""

    vertices: np.ndarray
    triangles: np.ndarray

    def transformed(self, T: np.ndarray) -> "Mesh":
        return Mesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.triangles.copy())

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        vs, fs, off = [], [], 0
        for m in meshes:
            vs.append(m.vertices)
            fs.append(m.triangles + off)
            off += len(m.vertices)
        return Mesh(np.concatenate(vs), np.concatenate(fs))


def box_mesh(size, center=(0.0, 0.0, 0.0), yaw: float = 0.0) -> Mesh:
    """Axis-aligned box of size (sx,sy,sz) (m) centred at ``center``, rotated by ``yaw`` around z."""
    sx, sy, sz = np.asarray(size, np.float64) / 2
    v = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
    f = np.array([
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # -x, +x
        [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # -y, +y
        [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # -z, +z
    ])
    v = v @ rot_z(yaw).T + np.asarray(center, np.float64)
    return Mesh(v, f)


def quad_mesh(corners) -> Mesh:
    """Planar quad from 4 corners (4,3) in order."""
    return Mesh(np.asarray(corners, np.float64), np.array([[0, 1, 2], [0, 2, 3]]))


def cylinder_mesh(radius: float, height: float, base=(0.0, 0.0, 0.0), segments: int = 24) -> Mesh:
    """Closed vertical cylinder standing on ``base``."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], 1)
    bot = np.column_stack([ring, np.zeros(segments)])
    top = np.column_stack([ring, np.full(segments, height)])
    v = np.concatenate([bot, top, [[0, 0, 0], [0, 0, height]]]) + np.asarray(base, np.float64)
    cb, ct = 2 * segments, 2 * segments + 1
    f = []
    for i in range(segments):
        j = (i + 1) % segments
        f += [[i, j, segments + j], [i, segments + j, segments + i], [cb, j, i], [ct, segments + i, segments + j]]
    return Mesh(v, np.array(f))


def sphere_mesh(radius: float, center=(0.0, 0.0, 0.0), n_lat: int = 12, n_lon: int = 24) -> Mesh:
    """UV sphere."""
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius + np.asarray(center, np.float64)
    f = []
    top, bot = 0, len(v) - 1
    idx = lambda r, c: 1 + r * n_lon + (c % n_lon)  # noqa: E731
    for c in range(n_lon):
        f.append([top, idx(0, c), idx(0, c + 1)])
        f.append([bot, idx(n_lat - 2, c + 1), idx(n_lat - 2, c)])
        for r in range(n_lat - 2):
            f += [[idx(r, c), idx(r + 1, c), idx(r + 1, c + 1)], [idx(r, c), idx(r + 1, c + 1), idx(r, c + 1)]]
    return Mesh(v, np.array(f))


def car_mesh(length: float = 4.2, width: float = 1.8) -> Mesh:
    """A car-like body + cabin in its own frame: x forward, y left, z up, origin on the ground."""
    body = box_mesh((length, width, 0.8), (0.0, 0.0, 0.2 + 0.4))
    cabin = box_mesh((length * 0.5, width * 0.9, 0.6), (-0.1 * length, 0.0, 1.0 + 0.3))
    return Mesh.concat([body, cabin])


# ----------------------------------------------------------------------------- objects

@dataclass
class SceneObject:
    """A static object: world-frame mesh and a material id."""

    name: str
    mesh: Mesh
    material: int


@dataclass(frozen=True)
class TrackMotion:
    """Room object moving on a horizontal ellipse, spinning and bobbing. pose(t) = T_wo."""

    radii: tuple[float, float]
    z: float
    omega: float  # rad/s along the ellipse
    phase: float
    spin: float  # rad/s around the object's z
    bob: float  # vertical amplitude (m)

    def pose(self, t: float) -> np.ndarray:
        th = self.phase + self.omega * t
        T = np.eye(4)
        T[:3, :3] = rot_z(self.spin * t + self.phase)
        T[:3, 3] = [self.radii[0] * np.cos(th), self.radii[1] * np.sin(th), self.z + self.bob * np.sin(2.0 * th)]
        return T


@dataclass(frozen=True)
class RoadMotion:
    """Car driving along the road curve at ``speed`` (m/s, negative = against s), ``lateral`` m right."""

    curve: ClosedCurve
    s0: float
    speed: float
    lateral: float

    def pose(self, t: float) -> np.ndarray:
        s = self.s0 + self.speed * t
        p = self.curve.position(s)[0] + self.lateral * self.curve.right(s)[0]
        fwd = self.curve.tangent(s)[0] * (1.0 if self.speed >= 0 else -1.0)
        left = np.array([-fwd[1], fwd[0], 0.0])
        T = np.eye(4)
        T[:3, :3] = np.stack([fwd, left, [0.0, 0.0, 1.0]], 1)
        T[:3, 3] = p
        return T


@dataclass
class MovingObject:
    """An independently moving rigid object: mesh in its own frame, material, motion.pose(t) = T_wo."""

    name: str
    mesh: Mesh
    material: int
    motion: TrackMotion | RoadMotion


@dataclass
class Light:
    """Fixed light: ``point`` position (m) or directional ``direction`` (unit, towards the light)."""

    kind: str  # "point" | "directional"
    vector: np.ndarray
    ambient: float = 0.4


@dataclass
class Scene:
    """A static world + moving objects, with materials and lighting."""

    kind: str
    seed: int
    objects: list[SceneObject]
    materials: list[Material]
    light: Light
    fps: float
    moving: list[MovingObject] = field(default_factory=list)
    sky: tuple[float, float, float] | None = None  # RGB in [0,1] where rays hit nothing
    curve: ClosedCurve | None = None  # street road centreline
    extent: np.ndarray | None = None  # room half sizes (x, y, z-height)

    def static_mesh(self) -> tuple[Mesh, np.ndarray]:
        """All static triangles in one mesh, and the object index (F,) of every triangle."""
        mesh = Mesh.concat([o.mesh for o in self.objects])
        owner = np.concatenate([np.full(len(o.mesh.triangles), k) for k, o in enumerate(self.objects)])
        return mesh, owner


def build_scene(kind: str, seed: int = 0, moving_objects: int = 0) -> Scene:
    """The scene of ``kind`` ('room' | 'street'), deterministic in (kind, seed, moving_objects)."""
    if kind == "room":
        return build_room(seed, moving_objects)
    if kind == "street":
        return build_street(seed, moving_objects)
    raise ValueError(f"unknown synthetic scene kind {kind!r}: expected 'room' or 'street'")


# ----------------------------------------------------------------------------- room

def room_track(extent: np.ndarray) -> tuple[float, float]:
    """Radii of the ellipse on which the room's moving objects travel (between the camera loop,
    at most 1.4 x 1.0 m, and the walls; each object adds up to 0.1 m)."""
    return float(extent[0] - 0.7), float(extent[1] - 0.65)


def build_room(seed: int, moving_objects: int = 0) -> Scene:
    """~6x5x3 m room with textured walls/floor/ceiling, a table, boxes, cylinders, spheres, a pillar."""
    rng = np.random.default_rng([seed, 1])
    hx, hy, H = 3.0 + rng.uniform(-0.3, 0.3), 2.5 + rng.uniform(-0.25, 0.25), ROOM_HEIGHT
    mats: list[Material] = []
    objs: list[SceneObject] = []

    def material(cells=(0.16, 0.3), **kw) -> int:
        mats.append(make_material(rng, cells, **kw))
        return len(mats) - 1

    # walls, floor, ceiling: separate objects with their own textures
    c = [[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]
    objs.append(SceneObject("floor", quad_mesh([[x, y, 0.0] for x, y in c]), material((0.25, 0.4))))
    objs.append(SceneObject("ceiling", quad_mesh([[x, y, H] for x, y in c]), material((0.25, 0.4))))
    for k in range(4):
        (x0, y0), (x1, y1) = c[k], c[(k + 1) % 4]
        objs.append(SceneObject(f"wall{k}", quad_mesh([[x0, y0, 0], [x1, y1, 0], [x1, y1, H], [x0, y0, H]]),
                                material()))

    # furniture keeps out of the moving objects' track band and of the camera loop
    ta, tb = room_track(np.array([hx, hy]))
    ea, eb = ta + 0.4, tb + 0.4
    placed: list[tuple[float, float, float, float]] = []

    def place(sx: float, sy: float) -> tuple[float, float] | None:
        for _ in range(400):
            x = rng.uniform(-hx + sx / 2 + 0.05, hx - sx / 2 - 0.05)
            y = rng.uniform(-hy + sy / 2 + 0.05, hy - sy / 2 - 0.05)
            corners = [(x + dx * sx / 2, y + dy * sy / 2) for dx in (-1, 1) for dy in (-1, 1)]
            if any((px / ea) ** 2 + (py / eb) ** 2 <= 1.0 for px, py in corners):
                continue
            if any(abs(x - qx) < (sx + qsx) / 2 + 0.1 and abs(y - qy) < (sy + qsy) / 2 + 0.1
                   for qx, qy, qsx, qsy in placed):
                continue
            placed.append((x, y, sx, sy))
            return x, y
        return None

    # table: top + 4 legs, along whichever free spot fits
    tw, td = rng.uniform(0.8, 1.05), rng.uniform(0.5, 0.6)
    spot = place(tw, td)
    if spot is not None:
        x, y = spot
        m = material((0.1, 0.18))
        parts = [box_mesh((tw, td, 0.05), (x, y, 0.75))]
        for dx in (-1, 1):
            for dy in (-1, 1):
                leg = (x + dx * (tw / 2 - 0.06), y + dy * (td / 2 - 0.06), 0.3625)
                parts.append(box_mesh((0.06, 0.06, 0.725), leg))
        objs.append(SceneObject("table", Mesh.concat(parts), m))
        ball = sphere_mesh(0.12, (x + tw / 4, y, 0.775 + 0.12))
        objs.append(SceneObject("ball_on_table", ball, material((0.05, 0.1))))
    for k in range(5):
        sx, sy, sz = rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8), rng.uniform(0.3, 1.1)
        spot = place(sx, sy)
        if spot is not None:
            box = box_mesh((sx, sy, sz), (spot[0], spot[1], sz / 2))
            objs.append(SceneObject(f"box{k}", box, material((0.08, 0.16))))
            if k == 0:
                r = min(sx, sy) * 0.35
                ball = sphere_mesh(r, (spot[0], spot[1], sz + r))
                objs.append(SceneObject("ball_on_box", ball, material((0.05, 0.1))))
    for k in range(2):
        r, h = rng.uniform(0.15, 0.3), rng.uniform(0.4, 1.2)
        spot = place(2 * r, 2 * r)
        if spot is not None:
            cyl = cylinder_mesh(r, h, (spot[0], spot[1], 0.0))
            objs.append(SceneObject(f"cylinder{k}", cyl, material((0.06, 0.12))))
    for k in range(2):
        r = rng.uniform(0.15, 0.3)
        spot = place(2 * r, 2 * r)
        if spot is not None:
            objs.append(SceneObject(f"sphere{k}", sphere_mesh(r, (spot[0], spot[1], r)), material((0.05, 0.1))))
    objs.append(SceneObject("pillar", cylinder_mesh(0.18, H, (0.0, 0.0, 0.0), segments=16), material((0.08, 0.14))))

    # independently moving boxes on the track band (own rng: the static scene does not depend on their number)
    mrng = np.random.default_rng([seed, 3])
    moving = []
    for k in range(int(moving_objects)):
        size = mrng.uniform(0.25, 0.4, 3)
        mats.append(make_material(mrng, (0.06, 0.1)))
        radii = (ta + mrng.uniform(0.0, 0.1), tb + mrng.uniform(0.0, 0.1))
        z = size[2] / 2 + 0.01 if k % 2 == 0 else mrng.uniform(0.8, 1.8)
        speed = mrng.uniform(0.3, 0.7) * (1 if mrng.uniform() < 0.5 else -1)
        motion = TrackMotion(radii=radii, z=float(z), omega=float(speed / np.mean(radii)),
                             phase=float(2 * np.pi * k / max(1, moving_objects) + mrng.uniform(-0.3, 0.3)),
                             spin=float(mrng.uniform(-1.0, 1.0)),
                             bob=0.0 if k % 2 == 0 else float(mrng.uniform(0, 0.2)))
        moving.append(MovingObject(f"mover{k}", box_mesh(size), len(mats) - 1, motion))

    light = Light("point", np.array([0.3 * hx, -0.2 * hy, 2.2]), ambient=0.42)
    return Scene("room", seed, objs, mats, light, fps=30.0, moving=moving, sky=None,
                 extent=np.array([hx, hy, H]))


# ----------------------------------------------------------------------------- street

def _along(curve: ClosedCurve, s, lateral, z=0.0) -> tuple[np.ndarray, np.ndarray]:
    """World points (N,3) at arc lengths s, ``lateral`` m right of the centreline, height z; and headings (N,)."""
    s = np.atleast_1d(np.asarray(s, np.float64))
    p = curve.position(s) + np.asarray(lateral, np.float64).reshape(-1, 1) * curve.right(s)
    p[:, 2] = z
    t = curve.tangent(s)
    return p, np.arctan2(t[:, 1], t[:, 0])


def build_street(seed: int, moving_objects: int = 0) -> Scene:
    """A closed circuit (~1.3 km) of a two-lane street: road plane with markings, kerbs/sidewalks,
    facades on both sides, parked cars and poles. Long sequences lap the circuit."""
    rng = np.random.default_rng([seed, 1])
    curve = ClosedCurve.road(seed)
    L = curve.length
    mats: list[Material] = []
    objs: list[SceneObject] = []

    def material(cells, **kw) -> int:
        mats.append(make_material(rng, cells, **kw))
        return len(mats) - 1

    lo, hi = curve.xy.min(0) - 150.0, curve.xy.max(0) + 150.0
    ground = material((0.45, 0.7), saturation=(0.0, 0.12), value=(0.15, 0.6))
    objs.append(SceneObject("ground", quad_mesh([[lo[0], lo[1], 0], [hi[0], lo[1], 0], [hi[0], hi[1], 0],
                                                 [lo[0], hi[1], 0]]), ground))
    mats.append(flat_material((0.92, 0.92, 0.88)))
    marking = len(mats) - 1
    s = np.arange(0.0, L - 6.0, 9.0)
    a, _ = _along(curve, s, -0.08, 0.005)
    b, _ = _along(curve, s + 3.0, -0.08, 0.005)
    c, _ = _along(curve, s + 3.0, 0.08, 0.005)
    d, _ = _along(curve, s, 0.08, 0.005)
    objs.append(SceneObject("markings", Mesh.concat([quad_mesh(q) for q in zip(a, b, c, d)]), marking))

    sidewalk = material((0.3, 0.45), saturation=(0.0, 0.25), value=(0.3, 0.85))
    walks = []
    seg = 10.0
    s = np.arange(0.0, L, seg) + seg / 2
    for side in (-1.0, 1.0):
        p, yaw = _along(curve, s, side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH / 2), 0.075)
        walks += [box_mesh((seg + 0.3, SIDEWALK_WIDTH, 0.15), pk, yk) for pk, yk in zip(p, yaw)]
    objs.append(SceneObject("sidewalks", Mesh.concat(walks), sidewalk))

    for side in (-1.0, 1.0):
        s = 0.0
        k = 0
        while s < L - 8.0:
            length = min(rng.uniform(8.0, 22.0), L - s)
            setback = rng.uniform(0.0, 2.5)
            depth, height = rng.uniform(6.0, 12.0), rng.uniform(6.0, 22.0)
            lat = side * (ROAD_HALF_WIDTH + SIDEWALK_WIDTH + setback + depth / 2)
            p, yaw = _along(curve, s + length / 2, lat, height / 2)
            objs.append(SceneObject(f"building{int(side)}_{k}", box_mesh((length, depth, height), p[0], yaw[0]),
                                    material((0.5, 1.3))))
            s += length + rng.choice([0.0, 0.0, 0.5, 3.0])
            k += 1
        # parked cars and poles
        s = rng.uniform(0, 8)
        while s < L - 8.0:
            if rng.uniform() < 0.6:
                p, yaw = _along(curve, s, side * PARKED_OFFSET)
                T = np.eye(4)
                T[:3, :3] = rot_z(yaw[0] + (np.pi if rng.uniform() < 0.5 else 0.0))
                T[:3, 3] = p[0]
                car = car_mesh(rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)).transformed(T)
                objs.append(SceneObject(f"car{int(side)}_{int(s)}", car, material((0.15, 0.35))))
            s += rng.uniform(6.0, 14.0)
        p, _ = _along(curve, np.arange(rng.uniform(0, 25), L - 1.0, 25.0), side * (ROAD_HALF_WIDTH + 0.6))
        poles = [cylinder_mesh(0.1, 5.0, pk, segments=10) for pk in p]
        objs.append(SceneObject(f"poles{int(side)}", Mesh.concat(poles), material((0.1, 0.2))))

    mrng = np.random.default_rng([seed, 3])
    s_cam = street_start(seed, curve)
    moving = []
    for k in range(int(moving_objects)):
        mats.append(make_material(mrng, (0.15, 0.3)))
        if k % 2 == 0:  # same lane, ahead, slightly faster than the camera: stays in view
            motion = RoadMotion(curve, s_cam + 10.0 + 9.0 * k + mrng.uniform(0, 4), float(mrng.uniform(10.5, 12.0)),
                                STREET_LANE)
        else:  # oncoming lane
            motion = RoadMotion(curve, s_cam + 40.0 + 30.0 * k + mrng.uniform(0, 10), -float(mrng.uniform(7.0, 11.0)),
                                -STREET_LANE)
        moving.append(MovingObject(f"mover{k}", car_mesh(), len(mats) - 1, motion))

    sun = np.array([0.45, 0.3, 0.84])
    light = Light("directional", sun / np.linalg.norm(sun), ambient=0.45)
    return Scene("street", seed, objs, mats, light, fps=10.0, moving=moving, sky=(0.62, 0.76, 0.95), curve=curve)
