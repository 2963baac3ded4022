"""Matching by projection: the level-aware window search (a grid built with the keypoints' octaves) must find
exactly the pairs of the plain window search followed by the level test, and the matches must not depend on
which of the two searches ran."""

import numpy as np

from pseudo_rgbd.slam.matcher import KeypointGrid, MatchQuery, search_by_projection


def _scene(seed: int = 0, n_kp: int = 1500, n_q: int = 900):
    rng = np.random.default_rng(seed)
    uv = rng.uniform([-2.0, -2.0], [642.0, 482.0], (n_kp, 2))  # undistorted keypoints may leave the image
    octave = rng.integers(0, 8, n_kp)
    desc = rng.integers(0, 256, (n_kp, 32), dtype=np.uint8)
    ur = np.where(rng.random(n_kp) < 0.7, uv[:, 0] - rng.uniform(1, 40, n_kp), np.nan)
    # queries near keypoints (descriptors a few bits off theirs) and some anywhere
    src = rng.integers(0, n_kp, n_q)
    q_uv = np.where(rng.random((n_q, 1)) < 0.8, uv[src] + rng.normal(0, 3, (n_q, 2)),
                    rng.uniform(-20, 660, (n_q, 2)))
    q_desc = desc[src].copy()
    flip = rng.integers(0, 32, (n_q, 4))
    np.bitwise_xor.at(q_desc, (np.arange(n_q)[:, None], flip), np.uint8(1 << 3))
    lvl = octave[src]
    q = MatchQuery(q_uv, np.where(rng.random(n_q) < 0.5, q_uv[:, 0] - 10, np.nan), q_desc,
                   7.5 * 1.2 ** lvl * rng.uniform(1, 2, n_q), lvl - 1, lvl + rng.integers(0, 2, n_q))
    return uv, octave, desc, ur, q, rng.random(n_kp) < 0.9


def test_the_level_aware_window_search_finds_the_same_pairs():
    for seed in range(3):
        uv, octave, _, _, q, _ = _scene(seed)
        plain = KeypointGrid(uv)
        qi, ki = plain.window_pairs(q.uv, q.radius)
        lvl = octave[ki]
        keep = (lvl >= q.level_lo[qi]) & (lvl <= q.level_hi[qi])
        expected = set(zip(qi[keep].tolist(), ki[keep].tolist()))
        for band in (16.0, 128.0, 1e4):
            qi2, ki2 = KeypointGrid(uv, octave=octave, level_band=band).window_level_pairs(
                q.uv, q.radius, q.level_lo, q.level_hi)
            got = list(zip(qi2.tolist(), ki2.tolist()))
            assert len(got) == len(set(got)) and set(got) == expected, (seed, band)
        # and the plain search itself against brute force: every keypoint inside each query's square window
        inside = (np.abs(uv[None, :, :] - q.uv[:, None, :]) <= q.radius[:, None, None]).all(axis=2)
        assert set(zip(qi.tolist(), ki.tolist())) == set(zip(*np.nonzero(inside))) and len(expected) > 1000


def test_matches_do_not_depend_on_the_window_search():
    for seed in range(3):
        uv, octave, desc, ur, q, free = _scene(seed)
        for ratio in (None, 0.8):
            a = search_by_projection(q, KeypointGrid(uv), octave, desc, ur, free, 100, ratio)
            b = search_by_projection(q, KeypointGrid(uv, octave=octave), octave, desc, ur, free, 100, ratio)
            assert len(a[0]) > 300
            for x, y in zip(a, b):
                np.testing.assert_array_equal(x, y)
