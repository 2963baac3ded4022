"""Saved maps (ORB-SLAM3's Atlas on disk): a run's keyframes, map points, covisibility, spanning tree, loop edges
and every session's frame records, written by ``run --save-map DIR`` and started from by ``run --load-map DIR``.

A map folder holds ``map.npz`` (the arrays below) and ``map.json`` (the manifest: format, version, the camera at
the tracking resolution, the vocabulary's identity, the depth and model that built the map, the SLAM settings,
the sessions, counts and the npz file's SHA-256). Both are written through a temporary file and a rename, the
manifest last, so a reader sees the previous map or the new one, never half of one. Poses are camera-to-world
``T_wc`` in map units (metres with sensor depth, the network's units for pseudo-RGBD). The keyframes' BoW vectors
are not stored: they follow from the descriptors and the vocabulary (checked by its SHA-256), and are recomputed
on loading. The format is described in docs/OUTPUTS.md ("Saved maps").
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError
from ..geometry.transforms import apply_T, inv_T
from ..io.trajectory import write_atomic
from .keyframe import KeyFrame
from .map import Map
from .map_point import MapPoints

MAP_FORMAT = "pseudo-rgbd-map"
MAP_FORMAT_VERSION = 1
MANIFEST = "map.json"
ARRAYS = "map.npz"
CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy")
POINT_FIELDS = ("pos", "desc", "normal", "dmin", "dmax", "visible", "found", "bad", "first_kf", "color")  # MapPoints


@dataclass
class SessionRecords:
    """Frame records of one session: source index, timestamp, reference keyframe id and the pose relative to
    it (R,4,4; T_wc = pose of ref_kf @ T_ref_c), tracked flag; ``info``: input, frames, depth, model, date."""

    index: np.ndarray
    stamp: np.ndarray
    ref_kf: np.ndarray
    T_ref_c: np.ndarray
    tracked: np.ndarray
    info: dict = field(default_factory=dict)


@dataclass
class SavedMap:
    """A map as loaded: the Map (keyframes with ``camera`` set to the saved camera), loop edges
    (candidate, current, T_cand_cur), the sessions' records, and the manifest."""

    map: Map
    loop_edges: list[tuple[int, int, np.ndarray]]
    sessions: list[SessionRecords]
    manifest: dict

    @property
    def camera(self) -> Camera:
        return Camera.from_dict(self.manifest["camera"])


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def session_poses(m: Map, s: SessionRecords) -> np.ndarray:
    """T_wc (R,4,4) of a session's frames at the map's current state (Map.frame_pose)."""
    return np.stack([m.frame_pose(int(k), T) for k, T in zip(s.ref_kf, s.T_ref_c)]) \
        if len(s.ref_kf) else np.zeros((0, 4, 4))


def map_identity(vocabulary_path: str | Path, slam_cfg, depth: str, model=None, model_dir: str | Path | None = None
                 ) -> dict:
    """What builds a map, for its manifest and the checks of check_compatible: the vocabulary and the depth
    model (SHA-256 of their files; the model's depth_unit_scale), the depth source, the SLAM settings (a SlamConfig)."""
    voc = Path(vocabulary_path)
    mid = None
    if depth == "net" and model is not None and model_dir is not None:
        f = Path(model_dir) / ((model.meta.get("files") or {}).get("depth") or "depth.onnx")
        mid = {"path": str(model_dir), "sha256": file_sha256(f) if f.is_file() else None,
               "depth_unit_scale": float(getattr(model, "depth_unit_scale", 1.0))}
    return {"vocabulary": {"file": voc.name, "sha256": file_sha256(voc)}, "depth": depth, "model": mid,
            "slam_config": slam_cfg.to_dict()}


# --------------------------------------------------------------------------------------------------- save
def save_map(out_dir: str | Path, m: Map, camera: Camera, loop_edges, sessions: list[SessionRecords],
             info: dict) -> dict:
    """Write the map ``m`` (call with its threads stopped or under its lock) to out_dir; ``info``: the identity
    fields of the manifest (vocabulary, depth, model, slam_config). Returns the manifest."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ids = sorted(m.keyframes)
    kfs = [m.keyframes[k] for k in ids]
    n_kp = np.array([len(k.uv) for k in kfs], np.int64)
    cat = (lambda name, shape, dt: np.concatenate([getattr(k, name) for k in kfs]).astype(dt)
           if kfs else np.zeros((0,) + shape, dt))
    covis = [(k.id, o, c) for k in kfs for o, c in k.covis.items()]
    pts = m.points
    n = pts.n
    obs = [(p, k, i) for p in range(n) for k, i in pts.obs[p].items()]
    eye_nan = np.full((4, 4), np.nan)
    arrays = {
        "kf_id": np.array(ids, np.int64),
        "kf_frame_id": np.array([k.frame_id for k in kfs], np.int64),
        "kf_index": np.array([k.index for k in kfs], np.int64),
        "kf_stamp": np.array([k.timestamp for k in kfs], np.float64),
        "kf_T_wc": np.array([k.T_wc for k in kfs], np.float64).reshape(-1, 4, 4),
        "kf_bad": np.array([k.bad for k in kfs], bool),
        "kf_segment": np.array([k.segment for k in kfs], np.int64),
        "kf_session": np.array([k.session for k in kfs], np.int64),
        "kf_parent": np.array([-1 if k.parent is None else k.parent for k in kfs], np.int64),
        "kf_T_parent_kf": np.array([eye_nan if k.T_parent_kf is None else k.T_parent_kf for k in kfs],
                                   np.float64).reshape(-1, 4, 4),
        "kf_n_kp": n_kp,
        "kp_uv": cat("uv", (2,), np.float64), "kp_octave": cat("octave", (), np.int64),
        "kp_angle": cat("angle", (), np.float32), "kp_desc": cat("desc", (32,), np.uint8),
        "kp_depth": cat("depth", (), np.float64), "kp_ur": cat("ur", (), np.float64),
        "kp_mp": cat("mp", (), np.int64),
        "covis": np.array(covis, np.int64).reshape(-1, 3),
        **{f"pt_{name}": getattr(pts, name)[:n] for name in POINT_FIELDS},
        "pt_obs": np.array(obs, np.int64).reshape(-1, 3),
        "loop_pair": np.array([(a, b) for a, b, _ in loop_edges], np.int64).reshape(-1, 2),
        "loop_T": np.array([T for _, _, T in loop_edges], np.float64).reshape(-1, 4, 4),
    }
    for j, s in enumerate(sessions):
        arrays.update({f"s{j}_index": np.asarray(s.index, np.int64), f"s{j}_stamp": np.asarray(s.stamp, np.float64),
                       f"s{j}_ref_kf": np.asarray(s.ref_kf, np.int64),
                       f"s{j}_T_ref_c": np.asarray(s.T_ref_c, np.float64).reshape(-1, 4, 4),
                       f"s{j}_tracked": np.asarray(s.tracked, bool)})
    tmp = out / (ARRAYS + ".tmp.npz")
    try:
        np.savez_compressed(tmp, **arrays)
        os.replace(tmp, out / ARRAYS)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    good = ~arrays["kf_bad"]
    manifest = {
        "format": MAP_FORMAT, "format_version": MAP_FORMAT_VERSION,
        "saved": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "camera": camera.to_dict(),
        **info,
        "next_kf_id": int(m._next_kf),
        "keyframes": int(good.sum()), "keyframes_culled": int((~good).sum()),
        "map_points": int(len(pts.good_ids())),
        "segments": sorted({int(s) for s in arrays["kf_segment"][good]}),
        "loop_edges": len(loop_edges),
        "sessions": [dict(s.info, frames_recorded=int(len(s.index)), tracked=int(np.sum(s.tracked)))
                     for s in sessions],
        "arrays": {"file": ARRAYS, "sha256": file_sha256(out / ARRAYS)},
    }
    write_atomic(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return manifest


# --------------------------------------------------------------------------------------------------- load
def read_manifest(map_dir: str | Path) -> dict:
    """map.json of a saved map; a one-line ConfigError naming the file and field when it is not one."""
    path = Path(map_dir) / MANIFEST
    if not path.is_file():
        raise ConfigError(f"{map_dir}: not a saved map (expected {MANIFEST}, written by `pseudo-rgbd run --save-map`)")
    try:
        man = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: expected a JSON map manifest ({e})") from None
    if not isinstance(man, dict) or man.get("format") != MAP_FORMAT:
        raise ConfigError(f"{path}: field 'format': expected {MAP_FORMAT!r}")
    if man.get("format_version") != MAP_FORMAT_VERSION:
        raise ConfigError(f"{path}: field 'format_version' = {man.get('format_version')!r}: expected "
                          f"{MAP_FORMAT_VERSION} (a map of another pseudo-rgbd version)")
    return man


def load_map(map_dir: str | Path) -> SavedMap:
    """Read a saved map (its npz checked against the manifest's SHA-256)."""
    man = read_manifest(map_dir)
    npz = Path(map_dir) / man.get("arrays", {}).get("file", ARRAYS)
    if not npz.is_file():
        raise ConfigError(f"{npz}: missing (the map's arrays, named in {MANIFEST})")
    if file_sha256(npz) != man["arrays"].get("sha256"):
        raise ConfigError(f"{npz}: SHA-256 differs from {MANIFEST} field 'arrays.sha256' (a damaged or mixed map)")
    try:
        with np.load(npz) as z:
            a = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ConfigError(f"{npz}: unreadable ({e})") from None
    cam = Camera.from_dict(man["camera"])
    m = Map()
    pts = MapPoints(max(int(len(a["pt_pos"])), 16))
    n = len(a["pt_pos"])
    pts.n = n
    for name in POINT_FIELDS:
        getattr(pts, name)[:n] = a[f"pt_{name}"]
    pts.obs = [{} for _ in range(n)]
    for p, k, i in a["pt_obs"].tolist():
        pts.obs[p][k] = i
    m.points = pts
    offs = np.concatenate([[0], np.cumsum(a["kf_n_kp"])])
    for r, kid in enumerate(a["kf_id"].tolist()):
        s = slice(offs[r], offs[r + 1])
        Tp = a["kf_T_parent_kf"][r]
        kf = KeyFrame.restore(
            kf_id=kid, frame_id=int(a["kf_frame_id"][r]), index=int(a["kf_index"][r]),
            timestamp=float(a["kf_stamp"][r]), camera=cam, uv=a["kp_uv"][s], octave=a["kp_octave"][s],
            angle=a["kp_angle"][s], desc=a["kp_desc"][s], depth=a["kp_depth"][s], ur=a["kp_ur"][s],
            mp=a["kp_mp"][s].copy(), T_wc=a["kf_T_wc"][r].copy(), bad=bool(a["kf_bad"][r]),
            segment=int(a["kf_segment"][r]), session=int(a["kf_session"][r]),
            parent=None if a["kf_parent"][r] < 0 else int(a["kf_parent"][r]),
            T_parent_kf=None if np.isnan(Tp).any() else Tp.copy())
        m.keyframes[kid] = kf
    for k, o, c in a["covis"].tolist():
        m.keyframes[k].covis[o] = c
    m._next_kf = int(man["next_kf_id"])
    edges = [(int(i), int(j), T.copy()) for (i, j), T in zip(a["loop_pair"].tolist(), a["loop_T"])]
    sessions = []
    for j, info in enumerate(man.get("sessions", [])):
        sessions.append(SessionRecords(a[f"s{j}_index"], a[f"s{j}_stamp"], a[f"s{j}_ref_kf"], a[f"s{j}_T_ref_c"],
                                       a[f"s{j}_tracked"], {k: v for k, v in info.items()
                                                            if k not in ("frames_recorded", "tracked")}))
    return SavedMap(m, edges, sessions, man)


def load_compatible(map_dir: str | Path, camera: Camera, identity: dict) -> tuple[SavedMap, list[str]]:
    """load_map + check_compatible against this run's camera (tracking resolution) and map_identity."""
    saved = load_map(map_dir)
    return saved, check_compatible(saved, camera, identity["vocabulary"], identity["depth"], identity["model"],
                                   map_dir)


def check_compatible(saved: SavedMap, camera: Camera, vocabulary: dict, depth: str, model: dict | None,
                     map_dir: str | Path) -> list[str]:
    """Refuse (ConfigError naming the mismatch) a map from another camera (at the tracking resolution) or
    vocabulary; returns warnings for another depth source or model (its scale may differ from the map's)."""
    man = saved.manifest
    path = Path(map_dir) / MANIFEST
    c = man["camera"]
    mine = camera.to_dict()
    for k in CAMERA_KEYS:
        if not np.isclose(float(c[k]), float(mine[k]), rtol=1e-6, atol=1e-6):
            raise ConfigError(f"{path}: field 'camera.{k}' = {c[k]}: the map was built with another camera "
                              f"(this input's is {mine[k]} at the tracking resolution)")
    if not np.allclose(c.get("distortion", [0] * 5), mine["distortion"], atol=1e-9):
        raise ConfigError(f"{path}: field 'camera.distortion' = {c.get('distortion')}: another camera "
                          f"(this input's is {mine['distortion']})")
    v = man.get("vocabulary", {})
    if v.get("sha256") != vocabulary.get("sha256"):
        raise ConfigError(f"{path}: field 'vocabulary.sha256': the map was built with another vocabulary "
                          f"({v.get('file')}; this run uses {vocabulary.get('file')})")
    warnings = []
    if man.get("depth") != depth:
        warnings.append(f"the map {map_dir} was built with --depth {man.get('depth')}, this run uses --depth {depth}: "
                        "its depth scale may differ (relocalisation rescales the depth to the map)")
    elif depth == "net" and any((man.get("model") or {}).get(k, d) != (model or {}).get(k, d)
                                for k, d in (("sha256", None), ("depth_unit_scale", 1.0))):
        warnings.append(f"the map {map_dir} was built with the model {(man.get('model') or {}).get('path')}, this "
                        f"run uses {(model or {}).get('path')}: its depth scale may differ (relocalisation rescales "
                        "the depth to the map)")
    return warnings


# ------------------------------------------------------------------------------------- sparse depth targets
def sparse_depth_targets(saved: SavedMap, min_obs: int = 3, session: int = -1) -> dict:
    """Label-free sparse depth of every tracked frame of a session (``run --adapt``'s targets,
    learning/sparse_depth.py): the map points of the frame's reference keyframe (its first unculled ancestor)
    that at least ``min_obs`` keyframes observe, projected with the frame's pose. Returns {source index: (uv (n,2)
    pixels of the saved camera, undistorted, at its tracking size, z (n,) camera depth in map units)}."""
    m, cam = saved.map, saved.camera
    s = saved.sessions[session]
    poses = session_poses(m, s)
    pts = m.points
    n = pts.n
    good = ~pts.bad[:n] & (np.fromiter((len(o) for o in pts.obs[:n]), np.int64, n) >= min_obs)
    out = {}
    for r, (kid, tracked) in enumerate(zip(s.ref_kf.tolist(), s.tracked.tolist())):
        kf = m.keyframes.get(int(kid)) if kid >= 0 else None
        while kf is not None and kf.bad and kf.parent is not None:
            kf = m.keyframes.get(kf.parent)
        if not tracked or kf is None or kf.bad:
            continue
        ids = kf.mp[kf.mp >= 0]
        ids = ids[good[ids]]
        if len(ids) == 0:
            continue
        uv, z = cam.project(apply_T(inv_T(poses[r]), pts.pos[ids]))
        ok = (z > 1e-6) & np.all((uv >= 0) & (uv < (cam.width, cam.height)), axis=1)
        if ok.any():
            out[int(s.index[r])] = (uv[ok].astype(np.float32), z[ok].astype(np.float32))
    return out
