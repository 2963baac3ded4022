"""Bag of binary words (DBoW2-style): a k-ary vocabulary tree of ORB descriptors, built by the project.

Training is hierarchical k-majority (k-means++ seeding, Hamming distance, bitwise majority centroids;
DBoW2 TemplatedVocabulary::HKmeansStep), run for all clusters of a level at once. A cluster with
at most k distinct descriptors ends in one leaf per descriptor. Leaves are the words; each word has
an idf weight log(N_images / n_images_with_word). ``transform`` gives the L1-normalised tf-idf BoW
vector and the direct index (node per feature at level ``di_level``, ORB-SLAM2's FeatureVector).

Tree layout (padded, vectorised look-up): nodes of level l (1..L) live in slots 0..k^l-1; the
children of slot j are slots j*k .. j*k+k-1 of level l+1. A leaf above level L is copied into child
slot 0 down to level L, so every descriptor descends exactly L levels. Word ids index valid slots
of level L. File format: compressed .npz (only valid slots stored).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import ModelError

_FAR = 1 << 16  # distance of an invalid child slot (> any Hamming distance of 256-bit descriptors)
FORMAT_VERSION = 1


def hamming_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """All Hamming distances (Na, Nb) between (Na,32) and (Nb,32) uint8 descriptors."""
    a64 = np.ascontiguousarray(a, dtype=np.uint8).view(np.uint64)
    b64 = np.ascontiguousarray(b, dtype=np.uint8).view(np.uint64)
    return _popsum(a64[:, None, :] ^ b64[None, :, :])


@dataclass
class BowVector:
    """Sparse L1-normalised tf-idf vector: words (M,) int32 sorted unique, values (M,) float64 > 0."""

    words: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return len(self.words)


def l1_score(a: BowVector, b: BowVector) -> float:
    """DBoW2 L1 score 1 - 0.5*|a - b|_1 of two L1-normalised vectors = sum of min over common words, in [0,1]."""
    common, ia, ib = np.intersect1d(a.words, b.words, assume_unique=True, return_indices=True)
    if len(common) == 0:
        return 0.0
    return float(np.minimum(a.values[ia], b.values[ib]).sum())


class Vocabulary:
    """A trained vocabulary tree. Use ``Vocabulary.load(path)`` / ``train_vocabulary(...)``."""

    def __init__(self, k: int, levels: int, slots: list[np.ndarray], descs: list[np.ndarray],
                 idf: np.ndarray, di_level: int = 2, meta: dict | None = None):
        """slots[l-1]: valid slot indices of level l (sorted); descs[l-1]: their descriptors;
        idf: weight per word (word w = w-th valid slot of level L)."""
        self.k = int(k)
        self.levels = int(levels)
        self.di_level = int(min(max(di_level, 1), levels))
        self.meta = dict(meta or {})
        self._slots = [np.asarray(s, np.int64) for s in slots]
        self._descs = [np.ascontiguousarray(d, np.uint8) for d in descs]
        self.idf = np.asarray(idf, np.float64)
        # padded per-level tables
        self._node64: list[np.ndarray] = []
        self._valid: list[np.ndarray] = []
        for lvl in range(1, self.levels + 1):
            n = self.k**lvl
            tab = np.zeros((n, 32), np.uint8)
            val = np.zeros(n, bool)
            tab[self._slots[lvl - 1]] = self._descs[lvl - 1]
            val[self._slots[lvl - 1]] = True
            # children of slot j of the level above are rows j*k..j*k+k-1: stored as (k^(l-1), k, 4)
            self._node64.append(tab.view(np.uint64).reshape(-1, self.k, 4))
            self._valid.append(np.where(val, 0, _FAR).astype(np.int32).reshape(-1, self.k))
        leaf_slots = self._slots[-1]
        self._word_of_slot = np.full(self.k**self.levels, -1, np.int64)
        self._word_of_slot[leaf_slots] = np.arange(len(leaf_slots))
        if len(self.idf) != len(leaf_slots):
            raise ModelError(f"vocabulary: {len(self.idf)} idf weights for {len(leaf_slots)} words")

    # ------------------------------------------------------------------------------------ properties
    @property
    def n_words(self) -> int:
        return len(self._slots[-1])

    @property
    def word_descriptors(self) -> np.ndarray:
        """(n_words, 32) uint8 descriptor of every word."""
        return self._descs[-1]

    def __repr__(self) -> str:
        return f"Vocabulary(k={self.k}, L={self.levels}, words={self.n_words})"

    # ------------------------------------------------------------------------------------ look-up
    def descend(self, desc: np.ndarray) -> np.ndarray:
        """Slot index at level L (N,) of each descriptor: greedy nearest child at every level."""
        d64 = np.ascontiguousarray(desc, dtype=np.uint8).reshape(-1, 32).view(np.uint64)[:, None, :]
        n = len(d64)
        cur = np.zeros(n, np.int64)
        for lvl in range(self.levels):
            dist = _popsum(self._node64[lvl][cur] ^ d64) + self._valid[lvl][cur]  # (N,k)
            cur = cur * self.k + dist.argmin(1)
        return cur

    def words_of(self, desc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(word id (N,), direct-index node id (N,) at level di_level) of each descriptor."""
        slot = self.descend(desc)
        return self._word_of_slot[slot], slot // self.k ** (self.levels - self.di_level)

    def transform(self, desc: np.ndarray) -> tuple[BowVector, np.ndarray]:
        """BoW vector (tf-idf, L1-normalised) and direct-index node id per descriptor (N,)."""
        if len(desc) == 0:
            return BowVector(np.zeros(0, np.int32), np.zeros(0)), np.zeros(0, np.int64)
        words, nodes = self.words_of(desc)
        return self.bow_from_words(words), nodes

    def bow_from_words(self, words: np.ndarray) -> BowVector:
        """tf-idf BoW vector of a bag of word ids; words with zero weight are dropped (as DBoW2)."""
        u, cnt = np.unique(words, return_counts=True)
        v = cnt * self.idf[u]
        keep = v > 0
        u, v = u[keep], v[keep]
        s = v.sum()
        if s > 0:
            v = v / s
        return BowVector(u.astype(np.int32), v)

    def score(self, a: BowVector, b: BowVector) -> float:
        return l1_score(a, b)

    # ------------------------------------------------------------------------------------ file
    def save(self, path: str | Path) -> None:
        """Write a compressed .npz (valid slots and descriptors per level, idf, parameters)."""
        arrs = {"k": np.int64(self.k), "levels": np.int64(self.levels), "di_level": np.int64(self.di_level),
                "version": np.int64(FORMAT_VERSION), "idf": self.idf.astype(np.float32),
                "meta": np.array(repr(self.meta))}
        for lvl in range(self.levels):
            arrs[f"slots{lvl + 1}"] = self._slots[lvl].astype(np.int32)
            arrs[f"desc{lvl + 1}"] = self._descs[lvl]
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p, "wb") as f:
            np.savez_compressed(f, **arrs)

    @staticmethod
    def load(path: str | Path) -> "Vocabulary":
        p = Path(path)
        if not p.is_file():
            raise ModelError(f"vocabulary {p}: file not found (build one with `pseudo-rgbd vocab build`)")
        try:
            z = np.load(p, allow_pickle=False)
            k, levels = int(z["k"]), int(z["levels"])
            slots = [z[f"slots{lvl}"] for lvl in range(1, levels + 1)]
            descs = [z[f"desc{lvl}"] for lvl in range(1, levels + 1)]
            idf = z["idf"]
            di = int(z["di_level"]) if "di_level" in z else 2
            meta_s = str(z["meta"]) if "meta" in z else "{}"
        except (KeyError, ValueError, OSError) as e:
            raise ModelError(f"vocabulary {p}: not a pseudo-rgbd vocabulary .npz ({e})") from None
        import ast

        try:
            meta = ast.literal_eval(meta_s)
        except (ValueError, SyntaxError):
            meta = {}
        return Vocabulary(k, levels, slots, descs, idf, di, meta)


# ---------------------------------------------------------------------------------------- training
_BITS = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).astype(np.int64)  # (256, 8), MSB first


def _majority(desc: np.ndarray, label: np.ndarray, n_labels: int, seg_chunk: int = 2048
              ) -> tuple[np.ndarray, np.ndarray]:
    """Bitwise-majority descriptor of each label (DBoW2 FORB::meanValue: bit set if >= ceil(n/2) ones).

    Labels with < 256 members: per-bit counts as byte fields of uint64 sums (8 bits per word, no carry);
    larger ones: byte-value histograms (one bincount per byte position).
    Returns (centroids (n_labels,32) uint8, counts (n_labels,))."""
    order = np.argsort(label, kind="stable")
    lab = label[order]
    counts = np.bincount(lab, minlength=n_labels)
    out = np.zeros((n_labels, 32), np.uint8)
    if len(lab) == 0:
        return out, counts
    starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    sizes = np.diff(np.r_[starts, len(lab)])
    small = sizes < 256
    if small.any():
        rows = np.repeat(small, sizes)
        bits = np.unpackbits(desc[order[rows]], axis=1)  # (R,256) 0/1 bytes
        s_sizes = sizes[small]
        s_starts = np.r_[0, np.cumsum(s_sizes)[:-1]]
        sums = np.add.reduceat(bits.view(np.uint64), s_starts, axis=0)  # byte fields = per-bit counts
        ones = sums.view(np.uint8).astype(np.int32)
        labs = lab[starts[small]]
        out[labs] = np.packbits((2 * ones >= s_sizes[:, None]).astype(np.uint8), axis=1)
    big = np.flatnonzero(~small)
    for i in range(0, len(big), seg_chunk):
        sel = big[i:i + seg_chunk]
        n_seg = len(sel)
        loc = np.repeat(np.arange(n_seg) * 256, sizes[sel])
        idx = np.concatenate([np.arange(starts[q], starts[q] + sizes[q]) for q in sel])
        d = desc[order[idx]]
        ones = np.empty((n_seg, 256), np.int64)
        for p in range(32):
            h = np.bincount(loc + d[:, p], minlength=n_seg * 256).reshape(n_seg, 256)
            ones[:, 8 * p:8 * p + 8] = h @ _BITS
        labs = lab[starts[sel]]
        out[labs] = np.packbits((2 * ones >= sizes[sel][:, None]).astype(np.uint8), axis=1)
    return out, counts


def _popsum(x: np.ndarray) -> np.ndarray:
    """Hamming weight over the last axis (4 uint64 words = one descriptor) as int32."""
    c = np.bitwise_count(x)
    return (c[..., 0] + c[..., 1]).astype(np.int32) + (c[..., 2] + c[..., 3])


def _dist_to(desc64: np.ndarray, cent64: np.ndarray) -> np.ndarray:
    return _popsum(desc64 ^ cent64)


def _kmeans_level(desc: np.ndarray, group: np.ndarray, n_groups: int, k: int, rng: np.random.Generator,
                  iters: int) -> tuple[np.ndarray, np.ndarray]:
    """k-majority of every group at once. desc (N,32) sorted by group, group (N,) in [0,n_groups).

    Returns (child label (N,) in [0,k), centroids (n_groups,k,32)); empty children have count 0."""
    n = len(desc)
    d64 = desc.view(np.uint64)
    gcount = np.bincount(group, minlength=n_groups)
    gstart = np.r_[0, np.cumsum(gcount)[:-1]]
    present = np.flatnonzero(gcount > 0)
    cent = np.zeros((n_groups, k, 32), np.uint8)
    # k-means++ seeding, per group in parallel
    first = gstart[present] + (rng.random(len(present)) * gcount[present]).astype(np.int64)
    cent[present, 0] = desc[first]
    dmin = _dist_to(d64, cent[group, 0].view(np.uint64)).astype(np.float64)
    for c in range(1, k):
        w = dmin**2
        cum = np.cumsum(w)
        before = np.r_[0.0, cum][gstart[present]]
        total = np.r_[0.0, cum][gstart[present] + gcount[present]] - before
        r = rng.random(len(present))
        target = before + r * total
        pick = np.searchsorted(cum, target, "right")
        lo, hi = gstart[present], gstart[present] + gcount[present] - 1
        rand_pick = lo + (rng.random(len(present)) * gcount[present]).astype(np.int64)
        pick = np.where(total > 0, np.clip(pick, lo, hi), rand_pick)
        cent[present, c] = desc[pick]
        dmin = np.minimum(dmin, _dist_to(d64, cent[group, c].view(np.uint64)))
    # Lloyd iterations with bitwise-majority centroids; the labels returned are nearest to the returned centroids
    label = None
    for it in range(iters + 1):
        c64 = cent.view(np.uint64).reshape(n_groups, k, 4)
        new = np.empty(n, np.int64)
        step = 131072
        for s in range(0, n, step):
            dd = _popsum(c64[group[s:s + step]] ^ d64[s:s + step, None, :])
            new[s:s + step] = dd.argmin(1)
        if label is not None and np.array_equal(new, label):
            break
        label = new
        if it == iters:
            break
        maj, cnt = _majority(desc, group * k + label, n_groups * k)
        maj = maj.reshape(n_groups, k, 32)
        has = cnt.reshape(n_groups, k) > 0
        cent[has] = maj[has]  # empty children keep their seed (they stay empty or win points back)
    return label, cent


def train_vocabulary(descriptors: np.ndarray, image_ids: np.ndarray, k: int = 10, levels: int = 5,
                     seed: int = 0, iters: int = 10, di_level: int = 2, meta: dict | None = None,
                     progress: bool = False) -> Vocabulary:
    """Hierarchical k-majority vocabulary of ORB descriptors (N,32) uint8; image_ids (N,) give the idf.

    Deterministic for a given seed and input order."""
    desc = np.ascontiguousarray(descriptors, np.uint8)
    img = np.asarray(image_ids, np.int64)
    if desc.ndim != 2 or desc.shape[1] != 32 or len(desc) == 0:
        raise ModelError(f"vocabulary training: expected (N,32) uint8 ORB descriptors, got {desc.shape}")
    if k < 2 or levels < 1 or k**levels > 2**21:
        raise ModelError(f"vocabulary training: k={k}, L={levels}: expected k >= 2, L >= 1, k^L <= 2^21")
    rng = np.random.default_rng(seed)
    slot = np.zeros(len(desc), np.int64)  # slot at the current level (root = 0)
    alive = np.ones(len(desc), bool)      # descriptors still to be split (not yet in a terminal leaf)
    slots_l: list[np.ndarray] = []
    descs_l: list[np.ndarray] = []
    terminal_prev = (np.zeros(0, np.int64), np.zeros((0, 32), np.uint8))  # leaves to copy down
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=levels, desc="vocabulary", unit="level")
    for lvl in range(1, levels + 1):
        new_slots, new_desc = [terminal_prev[0] * k], [terminal_prev[1]]
        idx = np.flatnonzero(alive)
        term_slots, term_desc = [], []
        if len(idx):
            order = idx[np.lexsort((np.arange(len(idx)), slot[idx]))]
            parents, inv = np.unique(slot[order], return_inverse=True)
            g = inv.astype(np.int64)
            n_groups = len(parents)
            # distinct descriptors per group: a group with <= k of them ends in one leaf each
            key = np.concatenate([g[:, None].astype(np.uint64), desc[order].view(np.uint64)], 1)
            _, first_of, uinv = np.unique(key, axis=0, return_index=True, return_inverse=True)
            uinv = uinv.reshape(-1)
            ug = g[first_of]
            n_distinct = np.bincount(ug, minlength=n_groups)
            small = n_distinct[g] <= k
            # small groups: children = distinct descriptors (in order of their first appearance)
            if small.any():
                sel_u = np.flatnonzero(small[first_of])
                sel_u = sel_u[np.lexsort((first_of[sel_u], ug[sel_u]))]
                grp = ug[sel_u]
                rank = np.arange(len(sel_u)) - np.r_[0, np.cumsum(np.bincount(grp, minlength=n_groups))][grp]
                child_slot = parents[grp] * k + rank
                term_slots.append(child_slot)
                term_desc.append(desc[order][first_of[sel_u]])
                slot_of_u = np.full(len(first_of), -1, np.int64)
                slot_of_u[sel_u] = child_slot
                members = order[small]
                slot[members] = slot_of_u[uinv[small]]
                alive[members] = False
            big = ~small
            if big.any():
                o_big = order[big]
                gb_par, gb = np.unique(g[big], return_inverse=True)
                label, cent = _kmeans_level(desc[o_big], gb.astype(np.int64), len(gb_par), k, rng, iters)
                cnt = np.bincount(gb * k + label, minlength=len(gb_par) * k).reshape(len(gb_par), k)
                gi, ci = np.nonzero(cnt > 0)
                par_slot = parents[gb_par]
                new_slots.append(par_slot[gi] * k + ci)
                new_desc.append(cent[gi, ci])
                slot[o_big] = par_slot[gb] * k + label
        if lvl == levels:
            alive[:] = False
        all_slots = np.concatenate(new_slots + term_slots)
        all_desc = np.concatenate(new_desc + term_desc) if len(all_slots) else np.zeros((0, 32), np.uint8)
        o = np.argsort(all_slots, kind="stable")
        slots_l.append(all_slots[o])
        descs_l.append(all_desc[o])
        # terminal leaves of this level (and earlier ones) are copied into child slot 0 of the next level
        if term_slots:
            terminal_prev = (np.concatenate([terminal_prev[0] * k] + term_slots),
                             np.concatenate([terminal_prev[1]] + term_desc))
        else:
            terminal_prev = (terminal_prev[0] * k, terminal_prev[1])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    vocab = Vocabulary(k, levels, slots_l, descs_l, np.zeros(len(slots_l[-1])), di_level, meta)
    # idf from the images each word occurs in
    words = vocab.words_of(desc)[0]
    n_img = len(np.unique(img))
    pair = np.unique(words.astype(np.int64) * (img.max() + 1) + img)
    n_i = np.bincount(pair // (img.max() + 1), minlength=vocab.n_words)
    vocab.idf = np.where(n_i > 0, np.log(n_img / np.maximum(n_i, 1)), 0.0)
    vocab.meta.update({"n_descriptors": int(len(desc)), "n_images": int(n_img), "seed": int(seed)})
    return vocab
