"""Keyframe database (inverted index over BoW words) and ORB-SLAM2's loop / relocalisation candidate
selection, plus the covisibility-consistency test of loop candidates.

Keyframes are integer ids. Covisibility comes from the caller as a mapping id -> {id: shared points}
(``KeyFrame.covis`` of the SLAM map has exactly this form), so this module needs no SLAM objects.
Not thread-safe by itself: callers share one database under ``KeyframeDatabase.lock``.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

import numpy as np

from .vocabulary import BowVector, l1_score

Covisibility = Mapping[int, Mapping[int, int]]  # kf id -> {covisible kf id: number of shared map points}


@dataclass
class Candidate:
    """A database hit: keyframe id, L1 score with the query, number of words in common."""

    kf_id: int
    score: float
    n_common: int


class KeyframeDatabase:
    """Inverted file: word -> keyframes containing it, with the word's weight in each keyframe."""

    def __init__(self):
        self.lock = threading.RLock()
        self._inv_kf: dict[int, list[int]] = {}
        self._inv_val: dict[int, list[float]] = {}
        self._bows: dict[int, BowVector] = {}
        self._erased: set[int] = set()

    def __len__(self) -> int:
        return len(self._bows)

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self._bows

    def bow(self, kf_id: int) -> BowVector:
        return self._bows[kf_id]

    def ids(self) -> list[int]:
        return list(self._bows)

    def add(self, kf_id: int, bow: BowVector) -> None:
        """Index keyframe kf_id (replaces an earlier entry of the same id)."""
        if kf_id in self._bows:
            self.erase(kf_id)
        self._bows[kf_id] = bow
        self._erased.discard(kf_id)
        for w, v in zip(bow.words.tolist(), bow.values.tolist()):
            self._inv_kf.setdefault(w, []).append(kf_id)
            self._inv_val.setdefault(w, []).append(v)

    def erase(self, kf_id: int) -> None:
        """Remove a (culled) keyframe: dropped lazily from the postings, at once from the results."""
        if self._bows.pop(kf_id, None) is not None:
            self._erased.add(kf_id)
            if len(self._erased) > 64:
                self._compact()

    def _compact(self) -> None:
        gone = self._erased
        for w in list(self._inv_kf):
            ks, vs = self._inv_kf[w], self._inv_val[w]
            keep = [i for i, k in enumerate(ks) if k not in gone]
            if len(keep) != len(ks):
                self._inv_kf[w] = [ks[i] for i in keep]
                self._inv_val[w] = [vs[i] for i in keep]
        self._erased = set()

    def clear(self) -> None:
        self.__init__()

    # ------------------------------------------------------------------------------------------ query
    def common(self, bow: BowVector, exclude: Iterable[int] = ()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keyframes sharing words with ``bow`` -> (ids, n common words, L1 scores), all vectorised.

        The L1 score of L1-normalised vectors is the sum over common words of min(a_w, b_w) (DBoW2 L1Score)."""
        words = bow.words.tolist()
        lists_k = [self._inv_kf.get(w, ()) for w in words]
        lens = np.fromiter((len(x) for x in lists_k), np.int64, len(lists_k))
        total = int(lens.sum())
        if total == 0:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0)
        ks = np.fromiter(itertools.chain.from_iterable(lists_k), np.int64, total)
        vs = np.fromiter(itertools.chain.from_iterable(self._inv_val.get(w, ()) for w in words), np.float64, total)
        qv = np.repeat(bow.values, lens)
        u, inv = np.unique(ks, return_inverse=True)
        n_common = np.bincount(inv, minlength=len(u))
        score = np.bincount(inv, weights=np.minimum(qv, vs), minlength=len(u))
        excl = set(exclude) | self._erased
        if excl:
            keep = ~np.isin(u, np.fromiter(excl, np.int64, len(excl)))
            u, n_common, score = u[keep], n_common[keep], score[keep]
        return u, n_common, score

    def query(self, bow: BowVector, exclude: Iterable[int] = (), max_results: int | None = None,
              min_score: float = 0.0) -> list[Candidate]:
        """Keyframes ranked by L1 score (best first), excluding ``exclude``, score >= min_score."""
        ids, nc, sc = self.common(bow, exclude)
        keep = sc >= min_score
        ids, nc, sc = ids[keep], nc[keep], sc[keep]
        order = np.lexsort((ids, -sc))
        if max_results is not None:
            order = order[:max_results]
        return [Candidate(int(ids[i]), float(sc[i]), int(nc[i])) for i in order]

    def min_covisible_score(self, bow: BowVector, covisible: Iterable[int]) -> float:
        """Lowest L1 score between ``bow`` and the indexed keyframes in ``covisible`` (1.0 if none):
        ORB-SLAM2's minScore of DetectLoop."""
        scores = [l1_score(bow, self._bows[k]) for k in covisible if k in self._bows]
        return min(scores) if scores else 1.0

    # ------------------------------------------------------------------------------ ORB-SLAM2 selection
    def _grouped(self, ids: np.ndarray, nc: np.ndarray, sc: np.ndarray, min_score: float,
                 neighbors: Callable[[int], Iterable[int]], common_ratio: float, retain_ratio: float
                 ) -> list[Candidate]:
        if len(ids) == 0:
            return []
        min_common = common_ratio * nc.max()
        strong = nc > min_common  # these have a score (mLoopScore in ORB-SLAM2)
        score_of = {int(k): float(s) for k, s, ok in zip(ids, sc, strong) if ok}
        common_of = dict(zip(ids.tolist(), nc.tolist()))
        matched = [(float(s), int(k)) for k, s, ok in zip(ids, sc, strong) if ok and s >= min_score]
        if not matched:
            return []
        acc = []
        for s, k in matched:
            best_s, best_k, acc_s = s, k, s
            for n in neighbors(k):
                if n in score_of and n != k:
                    acc_s += score_of[n]
                    if score_of[n] > best_s:
                        best_s, best_k = score_of[n], n
            acc.append((acc_s, best_k, best_s))
        best_acc = max(a for a, _, _ in acc)
        out: dict[int, Candidate] = {}
        for a, k, s in sorted(acc, key=lambda x: -x[0]):
            if a > retain_ratio * best_acc and k not in out:
                out[k] = Candidate(k, s, int(common_of.get(k, 0)))
        return list(out.values())

    def detect_loop_candidates(self, kf_id: int, bow: BowVector, covis: Covisibility, min_score: float,
                               n_neighbors: int = 10, common_ratio: float = 0.8, retain_ratio: float = 0.75
                               ) -> list[Candidate]:
        """ORB-SLAM2 KeyFrameDatabase::DetectLoopCandidates.

        Keyframes sharing words with kf_id but not covisible with it; those with more than
        common_ratio x the most common words and a score >= min_score; each is accumulated with its
        n_neighbors best covisibles that are also strong hits, represented by the best of its group;
        groups scoring more than retain_ratio x the best accumulated score are returned."""
        connected = set(covis.get(kf_id, {})) | {kf_id}
        ids, nc, sc = self.common(bow, connected)
        return self._grouped(ids, nc, sc, min_score, lambda k: best_covisibles(covis, k, n_neighbors),
                             common_ratio, retain_ratio)

    def detect_relocalization_candidates(self, bow: BowVector, covis: Covisibility, n_neighbors: int = 10,
                                         common_ratio: float = 0.8, retain_ratio: float = 0.75,
                                         exclude: Iterable[int] = ()) -> list[Candidate]:
        """ORB-SLAM2 KeyFrameDatabase::DetectRelocalizationCandidates (no covisibility exclusion, no min score)."""
        ids, nc, sc = self.common(bow, exclude)
        return self._grouped(ids, nc, sc, 0.0, lambda k: best_covisibles(covis, k, n_neighbors),
                             common_ratio, retain_ratio)


def best_covisibles(covis: Covisibility, kf_id: int, n: int) -> list[int]:
    """The n keyframes sharing most points with kf_id (ties by id)."""
    c = covis.get(kf_id, {})
    return [k for k, _ in sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))[:n]]


class ConsistencyChecker:
    """Covisibility consistency of loop candidates over consecutive keyframes (ORB-SLAM2 DetectLoop).

    Each candidate spans a group (itself + its covisible keyframes). A group consistent with (sharing
    a keyframe with) a group kept at the previous keyframe inherits its count + 1, otherwise starts at
    0. A candidate is accepted once its count reaches ``threshold`` (ORB-SLAM2: 3), i.e. when it is
    consistent with candidates of the ``threshold`` previous keyframes in a row. A keyframe without
    candidates clears all groups."""

    def __init__(self, threshold: int = 3):
        self.threshold = int(threshold)
        self.groups: list[tuple[frozenset[int], int]] = []

    def reset(self) -> None:
        self.groups = []

    def update(self, candidates: Iterable[int], covis: Covisibility) -> list[int]:
        """Feed the candidates of one new keyframe; returns the accepted (enough consistent) ones."""
        cands = list(candidates)
        if not cands:
            self.groups = []
            return []
        accepted: list[int] = []
        current: list[tuple[frozenset[int], int]] = []
        used = [False] * len(self.groups)
        for c in cands:
            group = frozenset(covis.get(c, {})) | {c}
            enough = False
            consistent_some = False
            for ig, (prev, n_prev) in enumerate(self.groups):
                if group & prev:
                    consistent_some = True
                    n_cur = n_prev + 1
                    if not used[ig]:
                        current.append((group, n_cur))
                        used[ig] = True
                    if n_cur >= self.threshold and not enough:
                        accepted.append(c)
                        enough = True
            if not consistent_some:
                current.append((group, 0))
        self.groups = current
        return accepted
