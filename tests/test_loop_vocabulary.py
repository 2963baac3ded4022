"""Bag-of-binary-words vocabulary: deterministic training, nearest-word look-up, tf-idf L1 scores."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pseudo_rgbd.errors import ModelError
from pseudo_rgbd.slam.loop.config import DEFAULT_VOCABULARY
from pseudo_rgbd.slam.loop.vocabulary import Vocabulary, hamming_matrix, l1_score, train_vocabulary


def _clustered_descriptors(n_centres=40, per=30, flips=12, seed=0):
    """Descriptors around random centres (a few bits flipped), with an image id each."""
    rng = np.random.default_rng(seed)
    centres = rng.integers(0, 256, (n_centres, 32), dtype=np.uint8)
    bits = np.unpackbits(centres, axis=1)
    out = []
    for c in range(n_centres):
        b = np.repeat(bits[c][None], per, 0)
        for r in range(per):
            idx = rng.choice(256, flips, replace=False)
            b[r, idx] ^= 1
        out.append(np.packbits(b, axis=1))
    desc = np.concatenate(out)
    img = rng.integers(0, 20, len(desc))
    return desc, img


def _orb(img: np.ndarray) -> np.ndarray:
    orb = cv2.ORB_create(800)
    _, d = orb.detectAndCompute(img, None)
    return d


def _texture(seed: int, size=(480, 640)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (size[0] // 8, size[1] // 8), dtype=np.uint8)
    img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    return cv2.GaussianBlur(img, (3, 3), 0)


def test_training_is_deterministic_for_a_seed():
    desc, img = _clustered_descriptors()
    a = train_vocabulary(desc, img, k=5, levels=3, seed=3)
    b = train_vocabulary(desc, img, k=5, levels=3, seed=3)
    c = train_vocabulary(desc, img, k=5, levels=3, seed=4)
    assert a.n_words == b.n_words
    assert np.array_equal(a.word_descriptors, b.word_descriptors)
    assert np.array_equal(a.idf, b.idf)
    assert np.array_equal(a.words_of(desc)[0], b.words_of(desc)[0])
    assert not (a.n_words == c.n_words and np.array_equal(a.word_descriptors, c.word_descriptors))


def test_flat_vocabulary_maps_to_the_nearest_word():
    desc, img = _clustered_descriptors(n_centres=16, per=25)
    voc = train_vocabulary(desc, img, k=16, levels=1, seed=0)
    rng = np.random.default_rng(7)
    q = rng.integers(0, 256, (500, 32), dtype=np.uint8)
    q = np.concatenate([q, desc[::7]])
    D = hamming_matrix(q, voc.word_descriptors)
    words, _ = voc.words_of(q)
    # the word found is at the minimum Hamming distance (ties: the lowest word id)
    assert np.array_equal(D[np.arange(len(q)), words], D.min(1))
    assert np.array_equal(words, D.argmin(1))


def test_tree_descends_greedily_to_nearest_children_and_training_points_reach_their_leaf():
    desc, img = _clustered_descriptors(n_centres=30, per=20, flips=20)
    voc = train_vocabulary(desc, img, k=4, levels=3, seed=1)
    # independent reference: descend level by level through the stored (slot, descriptor) lists
    levels = [dict(zip(s.tolist(), d)) for s, d in zip(voc._slots, voc._descs)]
    rng = np.random.default_rng(2)
    q = rng.integers(0, 256, (100, 32), dtype=np.uint8)
    slots = voc.descend(q)
    for n in range(len(q)):
        cur = 0
        for lvl in range(voc.levels):
            children = [cur * voc.k + c for c in range(voc.k) if cur * voc.k + c in levels[lvl]]
            d = hamming_matrix(q[n:n + 1], np.stack([levels[lvl][c] for c in children]))[0]
            cur = children[int(np.argmin(d))]
        assert cur == slots[n]
    # the words of a converged k-majority tree cover the training set: every training descriptor lands
    # on a valid word, and most are within the cluster spread of their word
    w, _ = voc.words_of(desc)
    assert (w >= 0).all()
    dist = (np.unpackbits(desc ^ voc.word_descriptors[w], axis=1)).sum(1)
    assert np.median(dist) <= 20


def test_identical_images_score_one_and_unrelated_images_low():
    imgs = [_texture(s) for s in range(6)]
    descs = [_orb(i) for i in imgs]
    voc = train_vocabulary(np.concatenate(descs), np.concatenate([np.full(len(d), i) for i, d in enumerate(descs)]),
                           k=10, levels=4, seed=0)
    shifted = _orb(np.roll(imgs[0], 40, axis=1)[:, 40:])
    unseen = _orb(_texture(9))
    for v, low in ((voc, 0.1), (Vocabulary.load(DEFAULT_VOCABULARY), 0.1)):
        a, _ = v.transform(descs[0])
        a2, _ = v.transform(_orb(imgs[0].copy()))
        b, _ = v.transform(descs[1])
        s, _ = v.transform(shifted)
        u, _ = v.transform(unseen)
        assert abs(a.values.sum() - 1.0) < 1e-9
        assert l1_score(a, a2) == pytest.approx(1.0)
        assert l1_score(a, b) < low
        assert l1_score(a, u) < 0.5 * l1_score(a, s)
        assert l1_score(a, s) > 0.3


def test_save_load_round_trip(tmp_path):
    desc, img = _clustered_descriptors()
    voc = train_vocabulary(desc, img, k=6, levels=2, seed=0)
    f = tmp_path / "v.npz"
    voc.save(f)
    back = Vocabulary.load(f)
    assert back.k == 6 and back.levels == 2 and back.n_words == voc.n_words
    b1, n1 = voc.transform(desc[:300])
    b2, n2 = back.transform(desc[:300])
    assert np.array_equal(b1.words, b2.words) and np.allclose(b1.values, b2.values) and np.array_equal(n1, n2)
    with pytest.raises(ModelError):
        Vocabulary.load(tmp_path / "missing.npz")


def test_shipped_vocabulary_is_small_and_fast():
    assert DEFAULT_VOCABULARY.is_file(), "models/vocab vocabulary missing (build with tools/build_vocab.sh)"
    assert DEFAULT_VOCABULARY.stat().st_size <= 20e6
    voc = Vocabulary.load(DEFAULT_VOCABULARY)
    assert voc.n_words > 10000
    d = _orb(_texture(11))
    import time

    voc.transform(d)
    t = time.perf_counter()
    for _ in range(5):
        bow, nodes = voc.transform(d)
    dt = (time.perf_counter() - t) / 5
    assert len(nodes) == len(d) and len(bow) > 0.5 * len(np.unique(voc.words_of(d)[0]))
    assert dt < 0.05, f"BoW transform of {len(d)} descriptors took {1000 * dt:.1f} ms"


def test_cli_vocab_build_and_info(tmp_path, capsys):
    from pseudo_rgbd.cli.main import main

    folder = tmp_path / "imgs"
    folder.mkdir()
    for s in range(3):
        cv2.imwrite(str(folder / f"{s:03d}.png"), _texture(s, (240, 320)))
    out = tmp_path / "v.npz"
    assert main(["vocab", "build", str(folder), "--out", str(out), "--k", "6", "--levels", "3"]) == 0
    voc = Vocabulary.load(out)
    assert voc.k == 6 and voc.levels == 3 and voc.meta["n_images"] == 3
    assert main(["vocab", "info", str(out)]) == 0
    assert "k=6, L=3" in capsys.readouterr().out
    # bad input: one-line error, exit code 1
    assert main(["vocab", "build", str(folder), "--out", str(tmp_path / "v.txt")]) == 1
    assert main(["vocab", "info", str(tmp_path / "missing.npz")]) == 1
    assert "error" in capsys.readouterr().err
