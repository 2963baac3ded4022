"""Vectorised ORB matching by projection (ORB-SLAM2 ORBmatcher::SearchByProjection, numpy).

Queries are projected map points (pixels, predicted level, descriptor); candidates are the frame's
keypoints inside a square window of the query's radius, on allowed pyramid levels. The window
search uses keypoints sorted by (row band, u) and binary search, so no Python loop runs per point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..features import hamming

_BIG = 1.0e6  # key stride of one row band (> image width + any radius)


class KeypointGrid:
    """Keypoints (N,2) sorted by (row band, u) for window queries; with their octaves (N,) also by
    (octave, row band of level_band px, u), so a query only meets the keypoints of its allowed levels (a
    taller band: fewer binary searches, more pairs for the |dv| test; 128 px was the fastest on 7-Scenes)."""

    def __init__(self, uv: np.ndarray, band: float = 16.0, octave: np.ndarray | None = None,
                 level_band: float = 128.0):
        self.uv = np.asarray(uv, dtype=np.float64)
        self.band = float(band)
        b = np.floor(self.uv[:, 1] / band)
        key = b * _BIG + self.uv[:, 0]
        self.order = np.argsort(key, kind="stable")
        self.skey = key[self.order]
        self.rank = np.empty(len(self.uv), np.int64)  # each keypoint's position in (row band, u) order
        self.rank[self.order] = np.arange(len(self.uv))
        self.octave = None
        if octave is not None and len(self.uv):
            self.octave = np.asarray(octave, dtype=np.int64)
            self.level_band = float(level_band)
            b = np.floor(self.uv[:, 1] / self.level_band)
            self.b0, self.n_bands = float(b.min()), int(b.max() - b.min()) + 1
            self.n_levels = int(self.octave.max()) + 1
            lkey = (self.octave * self.n_bands + (b - self.b0)) * _BIG + self.uv[:, 0]
            self.lorder = np.argsort(lkey, kind="stable")
            self.lskey = lkey[self.lorder]

    def window_pairs(self, q_uv: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All (query index, keypoint index) with |du| <= r and |dv| <= r, grouped by query (each query's
        keypoints in (row band, u) order)."""
        n = len(q_uv)
        if n == 0 or len(self.uv) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
        qu, qv = q_uv[:, 0], q_uv[:, 1]
        b_lo = np.floor((qv - r) / self.band)
        nband = (np.floor((qv + r) / self.band) - b_lo).astype(np.int64) + 1  # row bands each window reaches
        # one (query, band) row per band of each window: two binary searches over all of them at once
        qb = np.repeat(np.arange(n), nband)
        b = b_lo[qb] + _index_in_group(nband)
        return self._rows_pairs(self.skey, self.order, b * _BIG, qb, qu, qv, r)

    def window_level_pairs(self, q_uv: np.ndarray, radius: np.ndarray, level_lo: np.ndarray,
                           level_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """window_pairs restricted to keypoints with octave in [level_lo, level_hi] of their query (needs the
        octaves), grouped by query; the same pairs as window_pairs then that level test, in another order."""
        n = len(q_uv)
        if n == 0 or self.octave is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
        qu, qv = q_uv[:, 0], q_uv[:, 1]
        l_lo = np.maximum(np.asarray(level_lo, np.int64), 0)
        n_lvl = np.maximum(np.minimum(np.asarray(level_hi, np.int64), self.n_levels - 1) - l_lo + 1, 0)
        b_lo = np.maximum(np.floor((qv - r) / self.level_band), self.b0)
        n_b = np.maximum(np.minimum(np.floor((qv + r) / self.level_band), self.b0 + self.n_bands - 1) - b_lo + 1,
                         0).astype(np.int64)
        rows = n_lvl * n_b  # one (query, level, band) row each, all searched at once
        qr = np.repeat(np.arange(n), rows)
        j = _index_in_group(rows)
        nb = n_b[qr]
        base = ((l_lo[qr] + j // nb) * self.n_bands + (b_lo[qr] + j % nb - self.b0)) * _BIG
        return self._rows_pairs(self.lskey, self.lorder, base, qr, qu, qv, r)

    def _rows_pairs(self, skey: np.ndarray, order: np.ndarray, base: np.ndarray, qr: np.ndarray, qu: np.ndarray,
                    qv: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(query, keypoint) pairs of search rows: row k is query qr[k]'s keys base[k] + [u - r, u + r] in the
        sorted keys skey (keypoint order ``order``), then |dv| <= r."""
        lo = np.searchsorted(skey, base + (qu - r)[qr], "left")
        cnt = np.searchsorted(skey, base + (qu + r)[qr], "right") - lo
        if int(cnt.sum()) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        qi = np.repeat(qr, cnt)
        ki = order[np.repeat(lo, cnt) + _index_in_group(cnt)]
        keep = np.abs(self.uv[ki, 1] - qv[qi]) <= r[qi]
        return qi[keep], ki[keep]


def _index_in_group(counts: np.ndarray) -> np.ndarray:
    """0..c-1 for each group of c consecutive elements (counts (G,) >= 0): the position within its group."""
    return np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)


@dataclass
class MatchQuery:
    """Projected points to match. uv (M,2) predicted pixels; ur (M,) predicted right coordinate (or nan);
    desc (M,32); radius (M,) px; level_lo/level_hi (M,) allowed keypoint octaves; angle (M,) degrees or None."""

    uv: np.ndarray
    ur: np.ndarray
    desc: np.ndarray
    radius: np.ndarray
    level_lo: np.ndarray
    level_hi: np.ndarray
    angle: np.ndarray | None = None


def search_by_projection(q: MatchQuery, grid: KeypointGrid, kp_octave: np.ndarray, kp_desc: np.ndarray,
                         kp_ur: np.ndarray, kp_free: np.ndarray, th_dist: int, ratio: float | None,
                         kp_angle: np.ndarray | None = None, orientation_check: bool = False
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best keypoint for each query -> (query idx, keypoint idx, Hamming distance), one-to-one.

    Candidates: inside the window, octave in [level_lo, level_hi], keypoint free (kp_free), and for
    keypoints with depth (finite kp_ur) a right coordinate within the radius of the predicted one.
    Accepted: distance <= th_dist and (ratio test) best < ratio x second best when on the same level.
    """
    if grid.octave is not None:
        qi, ki = grid.window_level_pairs(q.uv, q.radius, q.level_lo, q.level_hi)
        ok = kp_free[ki]
    else:
        qi, ki = grid.window_pairs(q.uv, q.radius)
        lvl = kp_octave[ki]
        ok = (lvl >= q.level_lo[qi]) & (lvl <= q.level_hi[qi]) & kp_free[ki]
    if len(qi) == 0:
        return qi, ki, np.zeros(0, np.int64)
    ur_k = kp_ur[ki]
    ur_q = q.ur[qi]
    has = np.isfinite(ur_k) & np.isfinite(ur_q)
    ok &= ~has | (np.abs(np.where(has, ur_q - ur_k, 0.0)) <= q.radius[qi])
    qi, ki = qi[ok], ki[ok]
    if len(qi) == 0:
        return qi, ki, np.zeros(0, np.int64)
    d = hamming(q.desc[qi], kp_desc[ki])
    # by query, then distance, then the keypoint's (row band, u) position (one integer key)
    order = np.argsort((qi * 257 + d) * max(len(grid.rank), 1) + grid.rank[ki])
    qi, ki, d = qi[order], ki[order], d[order]
    first = np.r_[True, qi[1:] != qi[:-1]]
    fi = np.flatnonzero(first)
    bq, bk, bd = qi[fi], ki[fi], d[fi]
    # second best of the same query, if any
    has2 = np.zeros(len(fi), bool)
    nxt = fi + 1
    inb = nxt < len(qi)
    has2[inb] = qi[nxt[inb]] == bq[inb]
    acc = bd <= th_dist
    if ratio is not None:
        d2 = np.where(has2, d[np.minimum(nxt, len(d) - 1)], 1 << 20)
        l2 = np.where(has2, kp_octave[ki[np.minimum(nxt, len(ki) - 1)]], -1)
        same = has2 & (l2 == kp_octave[bk])
        acc &= ~(same & (bd > ratio * d2))
    bq, bk, bd = bq[acc], bk[acc], bd[acc]
    # one query per keypoint: the closest descriptor wins
    o = np.argsort(bd, kind="stable")
    _, u = np.unique(bk[o], return_index=True)
    sel = o[u]
    bq, bk, bd = bq[sel], bk[sel], bd[sel]
    if orientation_check and q.angle is not None and kp_angle is not None and len(bq) > 0:
        keep = rotation_consistent(kp_angle[bk] - q.angle[bq])
        bq, bk, bd = bq[keep], bk[keep], bd[keep]
    return bq, bk, bd


def rotation_consistent(dangle_deg: np.ndarray, n_bins: int = 30) -> np.ndarray:
    """Mask of angle differences in the three dominant histogram bins (ORB-SLAM2 ComputeThreeMaxima)."""
    rot = np.mod(dangle_deg, 360.0)
    b = np.minimum((rot * n_bins / 360.0).astype(np.int64), n_bins - 1)
    h = np.bincount(b, minlength=n_bins)
    top = np.argsort(-h, kind="stable")[:3]
    good = [top[0]] + [t for t in top[1:] if h[t] >= 0.1 * h[top[0]] and h[t] > 0]
    return np.isin(b, good)
