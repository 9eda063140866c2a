"""`colmap-known` and `colmap-sfm`: pycolmap 4.2.1 SIFT features on the left images, sequential
matching, then either triangulation with the traversal's own poses (`colmap-known`) or
incremental mapping with no poses (`colmap-sfm`), scaled and aligned to the traversal's poses by a
Sim(3) fit from full poses (a fit from camera centres alone is degenerate on a straight drive);
a model that registers too few frames or disagrees with those poses is retried with other
initialisation settings and, failing that, reported as unreliable.

Work files live in `recon/<backend>/work/`; each finished step leaves a marker there, so an
interrupted run resumes at the first unfinished step. A point's keyframe is the first frame
that observes it; every frame with points is a keyframe.
"""

import dataclasses
import functools
import json
import logging
import shutil
import warnings
from pathlib import Path

import cv2
import numpy as np

from core.config import WORKERS_MAX, ranged
from core.errors import DataError, WriteError
from core.files import write_text
from core.frames import invert_se3

from .cloud import Reconstruction

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class ColmapConfig:
    max_features: int = ranged(4096, 1, 10**6)
    overlap: int = ranged(5, 1, 1000)  # sequential matching: each image with the next N
    max_reprojection_error: float = ranged(
        2.0, 0.0, 100.0, open_lo=True
    )  # px; looser points are dropped
    min_track_length: int = ranged(2, 1, 1000)
    # colmap-sfm: tried in turn (degrees)
    init_tri_angles: tuple[float, ...] = ranged((4.0, 8.0, 2.0), 0.0, 90.0, open_lo=True)
    # colmap-sfm: metres RMS from the traversal's poses
    max_alignment_residual: float = ranged(0.3, 0.0, 1e4, open_lo=True)
    threads: int = ranged(
        1, 1, WORKERS_MAX
    )  # more is faster, but COLMAP then differs from run to run


def _name(i):
    return f"{i:06d}.png"


def _step(work, name, fn):
    marker = work / f".{name}.done"
    if not marker.exists():
        fn()
        marker.touch()


def run_colmap(t, n, backend, cfg, folder, fresh=False):
    import pycolmap  # imported here: the other backends must not need it

    pycolmap.logging.minloglevel = 2
    work = Path(folder) / "work"
    images, db = work / "images", work / "database.db"
    # the finished steps of an earlier run are reused only for the same frames and options
    settings = json.dumps(
        dict(frames=n, traversal=str(t.path), **dataclasses.asdict(cfg)), sort_keys=True
    )
    marker = work / "settings.json"
    if fresh or (work.exists() and (not marker.exists() or marker.read_text() != settings)):
        shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True, exist_ok=True)
    write_text(work / "settings.json", settings)

    def write_images():
        images.mkdir(exist_ok=True)
        for i in range(n):
            if not cv2.imwrite(
                str(images / _name(i)), cv2.cvtColor(t.image(i, "left"), cv2.COLOR_RGB2BGR)
            ):
                raise WriteError(
                    images / _name(i),  # imwrite raises nothing
                    "the PNG encoder could not write it (disk full or a file-size limit?)",
                )

    def extract():
        db.unlink(missing_ok=True)
        K = t.intrinsics("left")
        opts = pycolmap.FeatureExtractionOptions()
        opts.sift.max_num_features = cfg.max_features
        opts.num_threads = cfg.threads
        pycolmap.extract_features(
            db,
            images,
            image_names=[_name(i) for i in range(n)],
            camera_mode=pycolmap.CameraMode.SINGLE,
            reader_options=pycolmap.ImageReaderOptions(
                camera_model="PINHOLE", camera_params=f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
            ),
            extraction_options=opts,
            device=pycolmap.Device.cpu,
        )

    def match():
        m = pycolmap.FeatureMatchingOptions()
        m.num_threads = cfg.threads
        pycolmap.match_sequential(
            db,
            matching_options=m,
            pairing_options=pycolmap.SequentialPairingOptions(overlap=cfg.overlap),
            device=pycolmap.Device.cpu,
        )

    logger.info(f"{backend}: {n} images -> {work}")
    _step(work, "images", write_images)
    _step(work, "features", extract)
    _step(work, "matches", match)
    if backend == "colmap-known":
        rec, events = _triangulate(pycolmap, t, n, db, images, work, cfg)
    else:
        rec, events = _map(pycolmap, t, n, db, images, work, cfg)
    shutil.rmtree(images, ignore_errors=True)
    (work / ".images.done").unlink(missing_ok=True)
    return rec, events


def _frame_of(name, path):
    try:
        return int(Path(name).stem)
    except ValueError:
        raise DataError(path, f"unexpected image name {name!r} in the COLMAP database") from None


def _triangulate(pycolmap, t, n, db, images, work, cfg):
    database = pycolmap.Database.open(str(db))
    try:
        cameras = database.read_all_cameras()
        db_images = database.read_all_images()
    finally:
        database.close()
    rec = pycolmap.Reconstruction()
    for cam in cameras:
        rec.add_camera_with_trivial_rig(cam)
    for im in db_images:
        i = _frame_of(im.name, db)
        cam_from_world = pycolmap.Rigid3d(invert_se3(t.poses[i])[:3, :4])
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id),
            cam_from_world,
        )
    out = work / "triangulated"
    out.mkdir(exist_ok=True)
    rec = pycolmap.triangulate_points(rec, db, images, out)
    poses = t.poses[:n].copy()
    return collect(
        rec,
        t,
        n,
        poses,
        np.ones(n, bool),
        functools.partial(_frame_of, path=db),
        None,
        cfg.max_reprojection_error,
        cfg.min_track_length,
    ), []


def _map(pycolmap, t, n, db, images, work, cfg):
    """Incremental mapping, tried with each initial triangulation angle of `cfg.init_tri_angles`
    until the largest model covers most frames and agrees with the traversal's poses after the
    Sim(3) fit (forward motion makes COLMAP's initialisation fragile); the best one is kept."""
    events, best = [], None
    frame_of = functools.partial(_frame_of, path=db)
    for angle in cfg.init_tri_angles:
        opts = pycolmap.IncrementalPipelineOptions()
        # forward motion: the defaults find no initial pair in most runs (STACK.md)
        opts.mapper.init_max_forward_motion = 1.0
        opts.mapper.init_min_tri_angle = angle
        opts.mapper.init_min_num_inliers = 50
        opts.num_threads = 1  # with more threads the result changes from run to run
        opts.random_seed = 0
        out = work / f"sparse-{angle:g}"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        models = pycolmap.incremental_mapping(db, images, out, options=opts)
        if not models:
            continue
        rec = max(models.values(), key=lambda r: r.num_reg_images())
        attempt = align(rec, t, n, frame_of)
        if attempt is None:
            continue
        residual, valid = attempt[0], attempt[2]
        logger.info(
            f"colmap-sfm: init angle {angle:g} deg: {len(models)} model(s), largest "
            f"{int(valid.sum())}/{n} images, {residual:.3f} m from the traversal's poses after "
            f"Sim(3)"
        )
        score = (
            valid.sum() >= 0.8 * n and residual <= cfg.max_alignment_residual,
            valid.sum(),
            -residual,
        )
        if best is None or score > best[0]:
            best = (score, rec, attempt, len(models))
        if score[0]:
            break
    if best is None:
        raise DataError(
            t.path,
            "colmap-sfm: incremental mapping registered no images "
            "(no good initial pair: too little texture or motion?)",
        )
    (good, _, _), rec, (residual, aligned, valid, S), count = best
    if count > 1:
        events.append(
            dict(
                frame=-1,
                timestamp=-1,
                event="split",
                detail=f"{count} models; kept the largest ({int(valid.sum())} images)",
            )
        )
    if not good:
        detail = (
            f"best model registers {int(valid.sum())}/{n} images and lies {residual:.2f} m "
            f"(RMS) from the traversal's poses: unreliable"
        )
        events.append(dict(frame=-1, timestamp=-1, event="poor model", detail=detail))
        warnings.warn(f"{t.path}: colmap-sfm: {detail}", stacklevel=2)
    for i in np.flatnonzero(~valid):
        events.append(
            dict(
                frame=int(i),
                timestamp=int(t.timestamps[i]),
                event="unregistered",
                detail="COLMAP did not register this image",
            )
        )
    return collect(
        rec, t, n, aligned, valid, frame_of, S, cfg.max_reprojection_error, cfg.min_track_length
    ), events


def align(rec, t, n, frame_of):
    """(RMS centre residual, aligned poses, registered mask, Sim(3) 4x4) of a pycolmap model whose
    image names `frame_of` maps to frame indices below n (None: no such frame), or None."""
    est, valid = np.tile(np.eye(4), (n, 1, 1)), np.zeros(n, bool)
    for im in rec.images.values():
        i = frame_of(im.name)
        if im.has_pose and i is not None:
            est[i] = invert_se3(np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]))
            valid[i] = True
    if valid.sum() < 2:
        return None
    s, R, tr = fit_sim3(est[valid], t.poses[:n][valid])
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = s * R, tr
    aligned = est.copy()
    aligned[valid, :3, :3] = R @ est[valid, :3, :3]
    aligned[valid, :3, 3] = est[valid, :3, 3] @ (s * R).T + tr
    residual = float(
        np.sqrt(np.mean(np.sum((aligned[valid, :3, 3] - t.poses[:n][valid, :3, 3]) ** 2, 1)))
    )
    return residual, aligned, valid, S


def fit_sim3(est, ref):
    """(s, R, t) with ref ~ s R est + t for camera poses: R from the rotations (chordal mean of
    R_ref R_est^T), then s and t by least squares on the camera centres."""
    M = np.einsum("nij,nkj->ik", ref[:, :3, :3], est[:, :3, :3])
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    ce, cr = est[:, :3, 3] @ R.T, ref[:, :3, 3]
    me, mr = ce.mean(0), cr.mean(0)
    var = np.sum((ce - me) ** 2)
    s = float(np.sum((ce - me) * (cr - mr)) / var) if var > 1e-12 else 1.0
    return s, R, mr - s * me


def collect(rec, t, n, poses, valid, frame_of, S=None, max_error=np.inf, min_track_length=1):
    """A Reconstruction of a pycolmap model's points (mapped by the Sim(3) S), each owned by the
    first frame that observes it (`frame_of` as for `align`); points of no frame are left out."""
    xyz, owner = [], []
    for p in rec.points3D.values():
        if p.error > max_error or p.track.length() < min_track_length:
            continue
        frames = [
            i for e in p.track.elements if (i := frame_of(rec.images[e.image_id].name)) is not None
        ]
        if not frames:
            continue
        xyz.append(p.xyz)
        owner.append(min(frames))
    xyz = np.array(xyz, np.float64).reshape(-1, 3)
    if S is not None and len(xyz):
        xyz = xyz @ S[:3, :3].T + S[:3, 3]
    keyframes = np.unique(owner) if owner else np.zeros(0, int)
    return Reconstruction(xyz, owner, t.timestamps[:n], poses, valid, keyframes)
