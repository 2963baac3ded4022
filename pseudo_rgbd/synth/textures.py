"""Procedural, anti-aliased surface textures for the synthetic scenes.

A texture is a function of a 3D surface point (in the object's own frame, metres), the surface
normal there and the material. It is a random-colour mosaic: square cells of side ``cell`` on the
plane picked by the normal's dominant axis (triplanar mapping), each cell with a random palette
colour and, usually, an inner rectangle of another colour. Cell and rectangle corners give many
well-spread ORB/FAST corners; the colours come from an integer hash of the cell index, so the
pattern is deterministic and never repeats.

Anti-aliasing: each pixel's colour is the exact box filter of the mosaic over the pixel's
footprint on the surface (width ``w`` metres); when the footprint exceeds a cell the mosaic fades
to the palette mean (a mip-map of sorts), so far or grazing surfaces do not flicker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PALETTE_SIZE = 16


@dataclass(frozen=True)
class Material:
    """Texture parameters of one surface.

    palette: (16,3) float32 RGB in [0,1]; cell: mosaic cell side (m); seed: hash seed;
    rect_prob: probability that a cell has an inner rectangle; offset: (2,) shift of the
    mosaic grid (m), so that neighbouring objects do not share cell boundaries.
    """

    palette: np.ndarray
    cell: float
    seed: int
    rect_prob: float = 0.75
    offset: tuple[float, float] = (0.0, 0.0)


def random_palette(rng: np.random.Generator, saturation: tuple[float, float] = (0.2, 0.9),
                   value: tuple[float, float] = (0.12, 0.98)) -> np.ndarray:
    """(16,3) float32 RGB palette with evenly spread brightness (high contrast) and random hues."""
    n = PALETTE_SIZE
    v = np.linspace(value[0], value[1], n)
    rng.shuffle(v)
    h = rng.uniform(0.0, 1.0, n)
    s = rng.uniform(saturation[0], saturation[1], n)
    return hsv_to_rgb(h, s, v).astype(np.float32)


def hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N,3) RGB from hue/saturation/value arrays in [0,1]."""
    i = np.floor(h * 6.0).astype(int) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    table = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)]
    out = np.empty((len(h), 3))
    for k, (r, g, b) in enumerate(table):
        m = i == k
        out[m, 0], out[m, 1], out[m, 2] = r[m], g[m], b[m]
    return out


def make_material(rng: np.random.Generator, cell_range: tuple[float, float], **palette_kw) -> Material:
    """A material with a random palette, cell size drawn in ``cell_range`` (m) and a random seed."""
    return Material(
        palette=random_palette(rng, **palette_kw),
        cell=float(rng.uniform(*cell_range)),
        seed=int(rng.integers(1, 2**31 - 1)),
        rect_prob=float(rng.uniform(0.6, 0.9)),
        offset=(float(rng.uniform(0, 1)), float(rng.uniform(0, 1))),
    )


def flat_material(rgb: tuple[float, float, float], seed: int = 0) -> Material:
    """A uniformly coloured material (no texture), e.g. lane markings."""
    pal = np.tile(np.asarray(rgb, np.float32), (PALETTE_SIZE, 1))
    return Material(palette=pal, cell=1.0, seed=seed, rect_prob=0.0)


@dataclass(frozen=True)
class MaterialTable:
    """Per-material parameters stacked for vectorised lookups (index = material id)."""

    palettes: np.ndarray  # (M,16,3) float32
    means: np.ndarray  # (M,3) float32
    cells: np.ndarray  # (M,) float32
    seeds: np.ndarray  # (M,) uint32
    rect_thresh: np.ndarray  # (M,) uint32: a cell has a rectangle when hash byte < thresh
    offsets: np.ndarray  # (M,2) float32

    @staticmethod
    def build(materials: list[Material]) -> "MaterialTable":
        pal = np.stack([m.palette for m in materials]).astype(np.float32)
        return MaterialTable(
            palettes=pal,
            means=pal.mean(1),
            cells=np.array([m.cell for m in materials], np.float32),
            seeds=np.array([m.seed for m in materials], np.uint32),
            rect_thresh=np.array([round(256 * m.rect_prob) for m in materials], np.uint32),
            offsets=np.array([m.offset for m in materials], np.float32),
        )


def _fmix32(h: np.ndarray) -> np.ndarray:
    """MurmurHash3 finaliser on uint32 arrays (wrap-around arithmetic)."""
    h = h ^ (h >> np.uint32(16))
    h = h * np.uint32(0x85EBCA6B)
    h = h ^ (h >> np.uint32(13))
    h = h * np.uint32(0xC2B2AE35)
    return h ^ (h >> np.uint32(16))


def cell_hash(i: np.ndarray, j: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """uint32 hash of integer cell coordinates (i, j) and a per-material seed."""
    iu = i.astype(np.int64).astype(np.uint32)
    ju = j.astype(np.int64).astype(np.uint32)
    return _fmix32(iu * np.uint32(0x8DA6B343) ^ ju * np.uint32(0xD8163841) ^ _fmix32(seed))


def _byte(h: np.ndarray, shift: int) -> np.ndarray:
    return ((h >> np.uint32(shift)) & np.uint32(255)).astype(np.float32) * np.float32(1.0 / 255.0)


def _overlap(lo: np.ndarray, hi: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Length of [lo,hi] intersected with [a,b] (elementwise, >= 0)."""
    return np.maximum(np.minimum(hi, b) - np.maximum(lo, a), 0.0)


def triplanar_uv(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Surface coordinates (u, v) of points p (N,3) on the plane orthogonal to n's dominant axis."""
    ax = np.argmax(np.abs(n), axis=1)
    # axis 0 -> (y, z); axis 1 -> (x, z); axis 2 -> (x, y)
    u = np.where(ax == 0, p[:, 1], p[:, 0])
    v = np.where(ax == 2, p[:, 1], p[:, 2])
    return u.astype(np.float32), v.astype(np.float32)


def _cell_colour(ci, cj, lo_u, hi_u, lo_v, hi_v, seed, mat16, thresh, flat_pal) -> np.ndarray:
    """Integral (N,3) of the mosaic colour over the footprint box, restricted to cell (ci, cj).

    Cell-relative coordinates; the footprint box is [lo_u,hi_u] x [lo_v,hi_v] (cell units).
    """
    h1 = cell_hash(ci, cj, seed)
    h2 = _fmix32(h1 ^ np.uint32(0x9E3779B9))
    c0 = np.take(flat_pal, mat16 + (h1 & np.uint32(15)).astype(np.int32), axis=0)
    c1 = np.take(flat_pal, mat16 + ((h1 >> np.uint32(4)) & np.uint32(15)).astype(np.int32), axis=0)
    cell = _overlap(lo_u, hi_u, ci, ci + 1.0) * _overlap(lo_v, hi_v, cj, cj + 1.0)
    au, bu = 0.08 + 0.37 * _byte(h1, 8), 0.55 + 0.37 * _byte(h1, 16)
    av, bv = 0.08 + 0.37 * _byte(h2, 0), 0.55 + 0.37 * _byte(h2, 8)
    rect = _overlap(lo_u, hi_u, ci + au, ci + bu) * _overlap(lo_v, hi_v, cj + av, cj + bv)
    rect *= (h2 >> np.uint32(24)) < thresh
    c1 -= c0
    c1 *= rect[:, None]
    c0 *= cell[:, None]
    c0 += c1
    return c0


DETAIL_SCALE = 1.0 / 3.1  # cell size of the detail mosaic relative to the main one
DETAIL_WEIGHT = 0.4  # weight of the detail mosaic in the texture (it fades out with distance)


@dataclass
class _Pixels:
    """Per-pixel material parameters gathered once for all mosaic layers."""

    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    cell: np.ndarray
    off_u: np.ndarray
    off_v: np.ndarray
    seed: np.ndarray
    thresh: np.ndarray
    mat16: np.ndarray
    mean: np.ndarray

    @staticmethod
    def gather(u, v, w, mat, table: MaterialTable) -> "_Pixels":
        return _Pixels(u, v, w.astype(np.float32), np.take(table.cells, mat), np.take(table.offsets[:, 0], mat),
                       np.take(table.offsets[:, 1], mat), np.take(table.seeds, mat), np.take(table.rect_thresh, mat),
                       mat.astype(np.int32) * PALETTE_SIZE, np.take(table.means, mat, axis=0))

    def subset(self, idx: np.ndarray) -> "_Pixels":
        return _Pixels(*(np.take(getattr(self, f), idx, axis=0) for f in self.__dataclass_fields__))


def texture(u: np.ndarray, v: np.ndarray, w: np.ndarray, mat: np.ndarray, table: MaterialTable) -> np.ndarray:
    """Surface colour (N,3) float32: main mosaic plus a finer detail mosaic (two octaves, so that
    near surfaces have as many corners per pixel as far ones). Arguments as ``mosaic``."""
    px = _Pixels.gather(u, v, w, mat, table)
    main = _mosaic(px, table, 1.0, 0)
    detail = _mosaic(px, table, DETAIL_SCALE, 0x5BD1E995)
    main *= 1.0 - DETAIL_WEIGHT
    detail *= DETAIL_WEIGHT
    main += detail
    return main


def mosaic(u: np.ndarray, v: np.ndarray, w: np.ndarray, mat: np.ndarray, table: MaterialTable,
           scale: float = 1.0, seed_xor: int = 0) -> np.ndarray:
    """Box-filtered mosaic colour (N,3) float32 at surface coords (u,v) (m), footprint w (m).

    mat: (N,) material ids into ``table``; scale multiplies the materials' cell sizes and seed_xor
    changes their hash seeds (another, independent mosaic). The footprint (clamped to one cell)
    covers at most 2x2 cells; the neighbour cells are only evaluated where the footprint reaches them.
    """
    return _mosaic(_Pixels.gather(u, v, w, mat, table), table, scale, seed_xor)


def _mosaic(px: _Pixels, table: MaterialTable, scale: float, seed_xor: int) -> np.ndarray:
    cell = px.cell * np.float32(scale) if scale != 1.0 else px.cell
    ratio = px.w / cell
    active = ratio < 2.0  # elsewhere the footprint spans two cells or more: the mean colour
    if not active.all():
        col = px.mean.copy()
        idx = np.flatnonzero(active)
        if len(idx):
            col[idx] = _mosaic(px.subset(idx), table, scale, seed_xor)
        return col
    U = (px.u + px.off_u) / cell
    V = (px.v + px.off_v) / cell
    W = np.clip(ratio, 1e-3, 1.0)
    half = 0.5 * W
    box = (U - half, U + half, V - half, V + half)
    i0, j0 = np.floor(box[0]), np.floor(box[2])
    seed = px.seed ^ np.uint32(seed_xor)
    flat_pal = table.palettes.reshape(-1, 3)
    col = _cell_colour(i0, j0, *box, seed, px.mat16, px.thresh, flat_pal)
    over_u, over_v = box[1] > i0 + 1.0, box[3] > j0 + 1.0
    for du, dv, m in ((1.0, 0.0, over_u), (0.0, 1.0, over_v), (1.0, 1.0, over_u & over_v)):
        idx = np.flatnonzero(m)
        if len(idx):
            col[idx] += _cell_colour(np.take(i0, idx) + du, np.take(j0, idx) + dv, *(np.take(b, idx) for b in box),
                                     np.take(seed, idx), np.take(px.mat16, idx), np.take(px.thresh, idx), flat_pal)
    col *= (1.0 / (W * W))[:, None]
    # footprint larger than a cell: fade to the mean colour (reached at two cells)
    far = np.flatnonzero(ratio > 1.0)
    if len(far):
        a = np.clip(np.take(ratio, far) - 1.0, 0.0, 1.0)[:, None]
        col[far] = (1.0 - a) * col[far] + a * np.take(px.mean, far, axis=0)
    return col
