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
    """Keypoints (N,2) sorted by (row band, u) for window queries."""

    def __init__(self, uv: np.ndarray, band: float = 16.0):
        self.uv = np.asarray(uv, dtype=np.float64)
        self.band = float(band)
        b = np.floor(self.uv[:, 1] / band)
        key = b * _BIG + self.uv[:, 0]
        self.order = np.argsort(key, kind="stable")
        self.skey = key[self.order]

    def window_pairs(self, q_uv: np.ndarray, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """All (query index, keypoint index) with |du| <= r and |dv| <= r."""
        n = len(q_uv)
        if n == 0 or len(self.uv) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
        qu, qv = q_uv[:, 0], q_uv[:, 1]
        b_lo = np.floor((qv - r) / self.band)
        b_hi = np.floor((qv + r) / self.band)
        span = b_hi - b_lo  # bands after the first one that each query's window reaches
        nb = int(span.max()) + 1
        q_all, lo_all, cnt_all = [], [], []
        qidx = np.arange(n)
        for o in range(nb):
            sel = qidx if o == 0 else qidx[span >= o]  # only the queries whose window reaches band b_lo + o
            b = b_lo[sel] + o
            lo = np.searchsorted(self.skey, b * _BIG + qu[sel] - r[sel], "left")
            hi = np.searchsorted(self.skey, b * _BIG + qu[sel] + r[sel], "right")
            c = hi - lo
            m = c > 0
            q_all.append(sel[m]); lo_all.append(lo[m]); cnt_all.append(c[m])
        q = np.concatenate(q_all); lo = np.concatenate(lo_all); cnt = np.concatenate(cnt_all)
        total = int(cnt.sum())
        if total == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        qi = np.repeat(q, cnt)
        starts = np.cumsum(cnt) - cnt
        off = np.arange(total) - np.repeat(starts, cnt)
        ki = self.order[np.repeat(lo, cnt) + off]
        dv = np.abs(self.uv[ki, 1] - qv[qi])
        keep = dv <= r[qi]
        return qi[keep], ki[keep]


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
    qi, ki = grid.window_pairs(q.uv, q.radius)
    if len(qi) == 0:
        return qi, ki, np.zeros(0, np.int64)
    lvl = kp_octave[ki]
    ok = (lvl >= q.level_lo[qi]) & (lvl <= q.level_hi[qi]) & kp_free[ki]
    ur_k = kp_ur[ki]
    ur_q = q.ur[qi]
    has = np.isfinite(ur_k) & np.isfinite(ur_q)
    ok &= ~has | (np.abs(np.where(has, ur_q - ur_k, 0.0)) <= q.radius[qi])
    qi, ki = qi[ok], ki[ok]
    if len(qi) == 0:
        return qi, ki, np.zeros(0, np.int64)
    d = hamming(q.desc[qi], kp_desc[ki])
    order = np.lexsort((d, qi))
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
