"""Keyframe database (inverted index, L1 scores), ORB-SLAM2 candidate selection and consistency groups."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pseudo_rgbd.slam.loop.config import DEFAULT_VOCABULARY
from pseudo_rgbd.slam.loop.database import ConsistencyChecker, KeyframeDatabase
from pseudo_rgbd.slam.loop.vocabulary import BowVector, Vocabulary, l1_score


def _bow(words, values=None) -> BowVector:
    w = np.asarray(words, np.int32)
    v = np.ones(len(w)) if values is None else np.asarray(values, np.float64)
    o = np.argsort(w)
    return BowVector(w[o], v[o] / v.sum())


def test_query_scores_equal_the_l1_score_and_exclusions_apply():
    rng = np.random.default_rng(0)
    db = KeyframeDatabase()
    bows = {}
    for k in range(30):
        w = np.unique(rng.integers(0, 400, 60))
        bows[k] = _bow(w, rng.random(len(w)) + 0.1)
        db.add(k, bows[k])
    q = bows[7]
    res = db.query(q)
    assert res[0].kf_id == 7 and res[0].score == pytest.approx(1.0)
    for c in res:
        assert c.score == pytest.approx(l1_score(q, bows[c.kf_id]))
    scores = [c.score for c in res]
    assert scores == sorted(scores, reverse=True)
    res2 = db.query(q, exclude=[7, res[1].kf_id])
    assert res2[0].kf_id == res[2].kf_id
    db.erase(res[2].kf_id)
    assert db.query(q, exclude=[7, res[1].kf_id])[0].kf_id == res[3].kf_id


def test_loop_candidates_skip_covisible_and_low_scores_and_group_by_covisibility():
    # keyframes 0..2 form the old place (covisible with each other); 10..12 the current neighbourhood
    db = KeyframeDatabase()
    place = list(range(100))
    db.add(0, _bow(place[:80]))
    db.add(1, _bow(place[10:90]))
    db.add(2, _bow(place[20:100]))
    db.add(5, _bow(list(range(500, 560)) + place[:5]))  # unrelated, shares few words
    db.add(10, _bow(place[30:100] + list(range(200, 230))))  # covisible with the current keyframe
    db.add(11, _bow(list(range(300, 340)) + place[:2]))
    cur_bow = _bow(place[5:95])
    covis = {12: {10: 50, 11: 40}, 10: {12: 50, 11: 20}, 11: {12: 40, 10: 20},
             0: {1: 80, 2: 60}, 1: {0: 80, 2: 70}, 2: {0: 60, 1: 70}, 5: {}}
    min_score = db.min_covisible_score(cur_bow, covis[12])
    assert min_score == pytest.approx(min(l1_score(cur_bow, db.bow(10)), l1_score(cur_bow, db.bow(11))))
    cands = db.detect_loop_candidates(12, cur_bow, covis, min_score)
    ids = {c.kf_id for c in cands}
    assert ids and ids <= {0, 1, 2}
    assert 10 not in ids and 11 not in ids and 5 not in ids
    # the group 0-1-2 is represented by its best-scoring member
    best = max((0, 1, 2), key=lambda k: l1_score(cur_bow, db.bow(k)))
    assert best in ids
    # a minimum score above every candidate's score: nothing
    assert db.detect_loop_candidates(12, cur_bow, covis, 0.999) == []


def test_consistency_groups_accept_after_three_consecutive_keyframes():
    covis = {0: {1: 30}, 1: {0: 30, 2: 30}, 2: {1: 30, 3: 30}, 3: {2: 30}, 50: {51: 30}, 51: {50: 30}}
    chk = ConsistencyChecker(3)
    # candidates at consecutive keyframes, each group sharing a keyframe with the previous one
    assert chk.update([0], covis) == []   # count 0
    assert chk.update([1], covis) == []   # 1
    assert chk.update([2], covis) == []   # 2
    assert chk.update([3], covis) == [3]  # 3 -> accepted
    # interrupted by a keyframe without candidates: starts over
    chk = ConsistencyChecker(3)
    assert chk.update([0], covis) == []
    assert chk.update([1], covis) == []
    assert chk.update([], covis) == []
    assert chk.update([2], covis) == []
    assert chk.update([3], covis) == []
    # interrupted by an inconsistent (unrelated) candidate: also starts over
    chk = ConsistencyChecker(3)
    for c in ([0], [1], [50], [2], [3]):
        assert chk.update(c, covis) == []
    # [50] broke the chain: [2], [3] were counts 0, 1; two more consistent keyframes reach 3
    assert chk.update([2], covis) == []
    assert chk.update([3], covis) == [3]


def test_database_finds_the_revisited_view_of_a_synthetic_loop():
    import pseudo_rgbd.synth as synth
    voc = Vocabulary.load(DEFAULT_VOCABULARY)
    n = 120  # the room path is periodic: frame n would equal frame 0
    seq = synth.generate("room", n, width=320, height=240, seed=0)
    poses = seq.gt_poses()
    orb = cv2.ORB_create(1000)
    db = KeyframeDatabase()
    db_ids = list(range(0, 80, 8))
    for i in db_ids:
        _, d = orb.detectAndCompute(cv2.cvtColor(seq[i].image, cv2.COLOR_RGB2GRAY), None)
        db.add(i, voc.transform(d)[0])
    q = 116
    _, d = orb.detectAndCompute(cv2.cvtColor(seq[q].image, cv2.COLOR_RGB2GRAY), None)
    res = db.query(voc.transform(d)[0])
    dist = {i: np.linalg.norm(poses[i][:3, 3] - poses[q][:3, 3]) for i in db_ids}
    nearest = min(dist, key=dist.get)
    assert res[0].kf_id == nearest
    assert res[0].score > 1.5 * res[len(res) // 2].score


def test_covisible_within_hops():
    from pseudo_rgbd.slam.loop.loop_closing import covisible_within

    chain = {0: {1: 50}, 1: {0: 50, 2: 40}, 2: {1: 40, 3: 30}, 3: {2: 30}, 9: {}}
    assert covisible_within(chain, 0, 1) == {1}
    assert covisible_within(chain, 0, 2) == {1, 2}
    assert covisible_within(chain, 1, 2) == {0, 2, 3}
    assert covisible_within(chain, 0, 0) == set()
    assert covisible_within(chain, 9, 3) == set()
