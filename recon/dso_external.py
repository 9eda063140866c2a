"""`dso-external`: runs an installed stereo DSO executable on a traversal and reads back its
trajectory and point cloud.

The binary is given by `--dso-binary` or $DSO_BINARY. It is called, in `recon/dso-external/work/`,
with DSO's argument style:

    BINARY files=work/image_0 files_right=work/image_1 calib=work/camera.txt baseline=B
           times=work/times.txt preset=0 mode=1 nogui=1 quiet=1 output=work/out

(KITTI-style image folders `image_0/000000.png`, DSO's pinhole calibration file, one time per
line in seconds). It must write, in the first camera's frame (metres; OpenCV axes):

    out/poses.txt   "<frame> r11 r12 r13 t1 r21 r22 r23 t2 r31 r32 r33 t3" camera-to-world, per
                    tracked frame
    out/points.txt  "<keyframe frame> x y z", one point a line

Stock DSO prints rather than saves its points; a small output wrapper writing these two files is
all the patch it needs. The result is placed at the traversal's first pose.
"""

import logging
import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np

from core.errors import DataError, WriteError

from .cloud import Reconstruction

logger = logging.getLogger(__name__)

ENV = "DSO_BINARY"


def find_binary(given):
    path = given or os.environ.get(ENV, "")
    if not path:
        raise DataError(ENV, "no DSO executable: pass --dso-binary PATH or set $DSO_BINARY")
    resolved = shutil.which(path) or (path if Path(path).is_file() else None)
    if resolved is None:
        raise DataError(path, "DSO executable not found")
    if not os.access(resolved, os.X_OK):
        raise DataError(resolved, "DSO executable is not executable")
    return resolved


def _write_inputs(t, n, work):
    for cam, folder in (("left", "image_0"), ("right", "image_1")):
        d = work / folder
        d.mkdir(parents=True, exist_ok=True)
        for i in range(n):
            if not cv2.imwrite(
                str(d / f"{i:06d}.png"), cv2.cvtColor(t.image(i, cam), cv2.COLOR_RGB2GRAY)
            ):
                raise WriteError(
                    d / f"{i:06d}.png",  # imwrite raises nothing
                    "the PNG encoder could not write it (disk full or a file-size limit?)",
                )
    K = t.intrinsics("left")
    w, h = t.image_size
    (work / "camera.txt").write_text(
        f"Pinhole {K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]} 0\n{w} {h}\nnone\n{w} {h}\n"
    )
    (work / "times.txt").write_text(
        "".join(f"{i:06d} {ts / 1e6:.6f}\n" for i, ts in enumerate(t.timestamps[:n]))
    )


def _read_rows(path, width):
    if not path.is_file():
        raise DataError(path, "the DSO binary did not write this file")
    rows = []
    for line_no, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        tok = line.split()
        try:
            if len(tok) != width:
                raise ValueError(f"expected {width} values, got {len(tok)}")
            rows.append((int(tok[0]), *map(float, tok[1:])))
        except ValueError as e:
            raise DataError(path, f"malformed line: {e}", line=line_no) from None
        if not np.all(np.isfinite(rows[-1][1:])):
            raise DataError(path, "NaN or infinite value", line=line_no)
    return rows


def run_dso_external(t, n, binary, folder, timeout=None):
    exe = find_binary(binary)
    work = Path(folder) / "work"
    out = work / "out"
    shutil.rmtree(out, ignore_errors=True)  # never read a previous run's files
    out.mkdir(parents=True)
    _write_inputs(t, n, work)
    cmd = [
        exe,
        f"files={work / 'image_0'}",
        f"files_right={work / 'image_1'}",
        f"calib={work / 'camera.txt'}",
        f"baseline={t.baseline}",
        f"times={work / 'times.txt'}",
        "preset=0",
        "mode=1",
        "nogui=1",
        "quiet=1",
        f"output={out}",
    ]
    logger.info(f"dso-external: {' '.join(cmd)}")
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise DataError(exe, f"DSO did not finish within {timeout} s") from None
    except OSError as e:
        raise DataError(exe, f"could not run the DSO executable: {e}") from None
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise DataError(exe, f"DSO exited with status {proc.returncode}: " + " | ".join(tail))
    pose_rows = _read_rows(out / "poses.txt", 13)
    point_rows = _read_rows(out / "points.txt", 4)
    anchor = t.poses[0]
    poses, valid = np.tile(np.eye(4), (n, 1, 1)), np.zeros(n, bool)
    for i, *m in pose_rows:
        if not 0 <= i < n:
            raise DataError(out / "poses.txt", f"frame {i} is not one of the {n} frames given")
        P = np.eye(4)
        P[:3, :4] = np.reshape(m, (3, 4))
        poses[i], valid[i] = anchor @ P, True
    owner = np.array([r[0] for r in point_rows], int)
    xyz = np.array([r[1:] for r in point_rows], float).reshape(-1, 3)
    if len(owner) and (owner.min() < 0 or owner.max() >= n):
        raise DataError(out / "points.txt", f"a keyframe index outside 0..{n - 1}")
    xyz = xyz @ anchor[:3, :3].T + anchor[:3, 3]
    events = [
        dict(
            frame=int(i),
            timestamp=int(t.timestamps[i]),
            event="untracked",
            detail="DSO gave no pose for this frame",
        )
        for i in np.flatnonzero(~valid)
    ]
    for e in events[:5]:
        logger.info(f"dso-external: frame {e['frame']} ({e['timestamp']}): no pose from DSO")
    shutil.rmtree(work / "image_0", ignore_errors=True)
    shutil.rmtree(work / "image_1", ignore_errors=True)
    return Reconstruction(xyz, owner, t.timestamps[:n], poses, valid, np.unique(owner)), events
