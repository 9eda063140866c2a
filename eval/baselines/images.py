"""Input handling shared by the baselines: every baseline takes sequences of HxWx3 uint8 RGB
images in drive order; `fit` takes one such sequence or a list of them (one per traversal)."""

import cv2
import numpy as np

from core.errors import EvalError


def check_images(images, name="images"):
    """The images as a list of HxWx3 uint8 arrays, with a clear error for anything else."""
    images = list(images)
    if not images:
        raise EvalError(f"{name}: no images")
    for i, im in enumerate(images):
        im = np.asarray(im)
        if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
            raise EvalError(
                f"{name}[{i}]: expected an HxWx3 uint8 RGB image, got {im.dtype} {im.shape}"
            )
    return images


def sequences(train_images, poses=None):
    """[(images, poses or None)] per traversal, from one image sequence or a list of them."""
    train_images = list(train_images)
    single = bool(train_images) and np.ndim(train_images[0]) == 3
    seqs = [train_images] if single else train_images
    if poses is None:
        pose_list = [None] * len(seqs)
    else:
        pose_list = [poses] if single else list(poses)
        if len(pose_list) != len(seqs):
            raise EvalError(f"fit: {len(seqs)} image sequences but {len(pose_list)} pose arrays")
    out = []
    for k, (ims, P) in enumerate(zip(seqs, pose_list)):
        ims = check_images(ims, f"train sequence {k}")
        if P is not None and len(P) != len(ims):
            raise EvalError(f"train sequence {k}: {len(ims)} images but {len(P)} poses")
        out.append((ims, None if P is None else np.asarray(P, np.float64)))
    return out


def gray(image):
    """uint8 grey of an RGB image (ITU-R 601 weights, as MATLAB's rgb2gray)."""
    return cv2.cvtColor(np.asarray(image), cv2.COLOR_RGB2GRAY)
