"""The image formats of export-set (eval.export_set): VPR-Bench's layout, VPR-methods-evaluation's
and hloc's (see eval.export_set for what each holds), from the left camera's images with the
hood rows cut and resized (ExportImages)."""

import cv2
import numpy as np

from core.errors import ConfigError, DataError
from core.files import write_bytes, write_text
from core.frames import invert_se3, so3_to_quaternion
from learning.data import crop_and_resize
from recon.export_formats import add_colmap_image, colmap_model

from .export_positions import utm
from .vprbench import write_image_set


class ExportImages:
    """The left images of frames, hood rows cut and resized; K scaled alike."""

    def __init__(self, crop, size):
        self.crop, self.size, self.sizes = crop, tuple(size), {}

    def out_size(self, t):
        w, h = t.image_size
        if self.crop >= h:
            raise ConfigError(
                f"export-set: crop {self.crop} cuts all {h} rows of the images of {t.path}"
            )
        size = self.size if any(self.size) else (w, h - self.crop)
        self.sizes[t.name] = list(size)
        return size

    def __call__(self, t, frames):
        size = self.out_size(t)
        for i in frames:
            yield crop_and_resize(t.image(int(i), "left"), self.crop, size)

    def intrinsics(self, t):
        """K of the written images: the crop keeps the top-left origin, the resize scales it (in
        COLMAP's convention, pixel centres at +0.5, scaling is exact)."""
        w, h = t.image_size
        size = self.out_size(t)
        K = t.intrinsics("left").copy()
        K[0] *= size[0] / w
        K[1] *= size[1] / (h - self.crop)
        return K, size


def _encode(path, rgb, ext):
    ok, buf = cv2.imencode(
        ext,
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == ".jpg" else [],
    )
    if not ok:
        raise DataError(path, "could not encode the image")
    write_bytes(path, buf.tobytes())


def write_vprbench(folder, images, q, fq, db, fdb, gt):
    """VPR-Bench's layout (eval.vprbench.write_image_set), marked as sequences."""
    write_image_set(
        folder, images(q, fq), images(db, fdb), [np.flatnonzero(row) for row in gt], sequence=True
    )


def vpr_methods_name(t, i, position):
    """`@<UTM easting>@<UTM northing>@<traversal>@<timestamp>@.jpg` of frame i at UTM `position`."""
    easting, northing = float(position[1]), float(position[0])  # exact floats: repr
    return f"@{easting!r}@{northing!r}@{t.name}@{int(t.timestamps[i])}@.jpg"


def write_vpr_methods(folder, images, q, fq, db, fdb, gt):
    """queries/ and database/ of JPEGs named by their UTM positions (vpr_methods_name)."""
    for sub, t, f in (("queries", q, fq), ("database", db, fdb)):
        for i, position, rgb in zip(f, utm(t, f), images(t, f)):
            _encode(folder / sub / vpr_methods_name(t, i, position), rgb, ".jpg")


def write_hloc(folder, images, q, fq, db, fdb, gt):
    """hloc's images, lists, ground-truth pairs and query poses, and the database images' COLMAP
    model at their poses."""
    names = {}
    for sub, t, f in (("query", q, fq), ("db", db, fdb)):
        names[sub] = [f"{sub}/{int(t.timestamps[i])}.png" for i in f]
        for name, rgb in zip(names[sub], images(t, f)):
            _encode(folder / "images" / name, rgb, ".png")
    K, (w, h) = images.intrinsics(q)
    camera = " ".join(repr(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    write_text(
        folder / "queries_with_intrinsics.txt",
        "".join(f"{n} PINHOLE {w} {h} {camera}\n" for n in names["query"]),
    )
    write_text(folder / "db_list.txt", "".join(n + "\n" for n in names["db"]))
    write_text(
        folder / "pairs-query-gt.txt",
        "".join(f"{names['query'][a]} {names['db'][b]}\n" for a, b in zip(*np.nonzero(gt))),
    )
    lines = []
    for name, pose in zip(names["query"], q.poses[fq]):
        T = invert_se3(pose)  # hloc's results: world-to-camera, quaternion w first
        values = (*so3_to_quaternion(T[:3, :3]), *T[:3, 3])
        lines.append(" ".join([name, *(repr(float(v)) for v in values)]) + "\n")
    write_text(folder / "query_poses.txt", "".join(lines))
    K, size = images.intrinsics(db)
    model = colmap_model(K, size)
    for image_id, (name, pose) in enumerate(zip(names["db"], db.poses[fdb]), 1):
        add_colmap_image(model, image_id, name, pose)
    (folder / "sfm_reference").mkdir()
    model.write_binary(str(folder / "sfm_reference"))
