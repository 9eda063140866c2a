"""Images of a traversal: the Bayer GBRG mosaic the Bumblebee XB3 records and its demosaicing,
and the PNG files of images, depth and masks."""

from pathlib import Path

import cv2
import numpy as np

from core.errors import DataError
from core.files import write_bytes

DEPTH_SCALE = 1000.0  # sim depth PNGs hold millimetres; 0 = no surface or beyond 65.535 m


def mosaic_gbrg(rgb):
    """The Bayer GBRG mosaic the Bumblebee XB3 records: rows G B G B... / R G R G..."""
    rgb = np.asarray(rgb)
    m = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    m[0::2, 0::2] = rgb[0::2, 0::2, 1]
    m[0::2, 1::2] = rgb[0::2, 1::2, 2]
    m[1::2, 0::2] = rgb[1::2, 0::2, 0]
    m[1::2, 1::2] = rgb[1::2, 1::2, 1]
    return m


# OpenCV names Bayer codes by the second row: GBRG is COLOR_BayerGR2RGB. "bilinear" is what the
# RobotCar SDK does; "vng" (variable number of gradients) gave recon.stereo_dso's stereo less
# biased disparities on the simulator's renders
DEMOSAIC = {"bilinear": cv2.COLOR_BayerGR2RGB, "vng": cv2.COLOR_BayerGR2RGB_VNG}


def demosaic_gbrg(mosaic, method="bilinear"):
    if method not in DEMOSAIC:
        raise ValueError(f"demosaic {method!r} is none of {sorted(DEMOSAIC)}")
    return cv2.cvtColor(mosaic, DEMOSAIC[method])


def encode_png(path, array):
    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise DataError(path, "could not encode PNG")
    write_bytes(path, buf.tobytes())


def read_png(path, flags=cv2.IMREAD_UNCHANGED):
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "image missing")
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DataError(path, "unreadable or corrupt image")
    return img
