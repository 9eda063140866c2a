"""DenseVLAD (Torii et al., CVPR 2015 / TPAMI 2018) after the authors' 247code
(`at_image2densevlad.m`, `relja_computeVLAD.m`, `relja_rootsift.m`):
grey image resized to at most 640 px then halved, dense SIFT at bin sizes 4, 6, 8, 10 px every
2 px, RootSIFT, hard assignment to a vocabulary of 128 centres (k-means on training
descriptors, centres L2-normalised), VLAD with intra-normalisation and global L2 (16384-D),
PCA whitening to 256 without mean subtraction, L2.

SIFT is OpenCV's descriptor on a dense upright keypoint grid (keypoint size = bin / 1.5, as
OpenCV's bins are 1.5 x size wide) instead of vl_phow: OpenCV smooths with its own base sigma
(1.6) instead of bin / 6, and vl_phow's contrast threshold (zeroing flat descriptors) has no
OpenCV counterpart, so flat patches keep their (normalised) descriptor.

An image whose shorter side (after the 640 px cap) is below `min_side`, the size at which the
largest bin still gives one descriptor, is resized up to it (aspect kept; bicubic, MATLAB
imresize's default) instead of being refused: a thumbnail in a set no longer stops the set.
"""

from dataclasses import dataclass

import cv2
import faiss
import numpy as np

from core.config import COUNT_MAX, SEED_MAX, from_dict, ranged
from core.errors import ConfigError, EvalError
from learning.pca import PCA

from ..metrics import pairwise_distances
from .images import check_images, gray, sequences


@dataclass
class DenseVLADConfig:
    max_side: int = ranged(640, 16, 8192)  # resize to at most this, then halve (vl_imdown)
    halve: bool = True
    bin_sizes: tuple[int, ...] = ranged((4, 6, 8, 10), 1, 64)
    step: int = ranged(2, 1, 256)  # grid spacing in px (after halving)
    vocabulary: int = ranged(128, 1, 4096)  # the VLAD has 128 x this many dimensions
    pca_dim: int | None = ranged(256, 1, 65536)  # None: the raw 16384-D VLAD
    kmeans_descriptors: int = ranged(200_000, 1, COUNT_MAX)  # the paper used 25 M on a GPU cluster
    seed: int = ranged(0, 0, SEED_MAX)


def rootsift(desc):
    """relja_rootsift: sqrt(x / (sum |x| + 1e-12)) per descriptor."""
    desc = np.asarray(desc, np.float32)
    return np.sqrt(desc / (np.abs(desc).sum(1, keepdims=True) + 1e-12))


def vlad(desc, centres):
    """Hard-assignment VLAD with intra-normalisation then global L2 (vl_vlad
    'NormalizeComponents'): (K*D,) float32."""
    k, d = centres.shape
    index = faiss.IndexFlatL2(d)
    index.add(np.ascontiguousarray(centres, np.float32))
    assign = index.search(np.ascontiguousarray(desc, np.float32), 1)[1][:, 0]
    v = np.zeros((k, d), np.float64)
    np.add.at(v, assign, desc)
    v -= np.bincount(assign, minlength=k)[:, None] * centres
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    v = v.ravel()
    return (v / max(np.linalg.norm(v), 1e-12)).astype(np.float32)


class DenseVLAD:
    """DenseVLAD baseline; parameters as DenseVLADConfig. Distances are L2."""

    metric = "l2"

    def __init__(self, **params):
        self.config = from_dict(
            DenseVLADConfig, params, "densevlad"
        )  # unknown keys, wrong types: ConfigError
        if not self.config.bin_sizes:
            raise ConfigError("densevlad.bin_sizes: give at least one bin size")
        self.sift = cv2.SIFT_create()
        self.centres = self.pca = None

    def __getstate__(self):  # OpenCV's SIFT does not pickle: the fitted state without it
        return {k: v for k, v in self.__dict__.items() if k != "sift"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.sift = cv2.SIFT_create()

    @property
    def min_side(self):
        """Shortest image side (px, before halving) with a 4 x 4-bin window of the largest bin
        inside it."""
        need = 4 * max(self.config.bin_sizes) + 1
        return 2 * need if self.config.halve else need

    def _capped(self, shape):
        """(h, w) of an image of `shape` after the max_side cap."""
        h, w = shape[:2]
        s = min(1.0, self.config.max_side / max(h, w))
        return (round(h * s), round(w * s)) if s < 1 else (h, w)

    def resized_up(self, shape):
        """Whether an image of `shape` is below min_side and resized up to it."""
        return min(self._capped(shape)) < self.min_side

    def local_descriptors(self, image):
        """(n x 128) dense RootSIFT of one RGB image, all scales together."""
        c = self.config
        g = gray(image)
        h, w = self._capped(g.shape)
        if (h, w) != g.shape:
            g = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA)
        if min(h, w) < self.min_side:  # as resized_up
            s = self.min_side / min(h, w)
            g = cv2.resize(
                g,
                (max(self.min_side, round(w * s)), max(self.min_side, round(h * s))),
                interpolation=cv2.INTER_CUBIC,
            )
        if c.halve:
            g = cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2), interpolation=cv2.INTER_AREA)
        kps = []
        for b in c.bin_sizes:
            m = 2 * b  # half the 4 x 4-bin window: keep descriptors inside the image
            for y in range(m, g.shape[0] - m, c.step):
                kps += [
                    cv2.KeyPoint(float(x), float(y), b / 1.5, 0)
                    for x in range(m, g.shape[1] - m, c.step)
                ]
        _, desc = self.sift.compute(g, kps)
        return rootsift(desc)

    def raw_descriptors(self, images):
        if self.centres is None:
            raise EvalError("densevlad: fit() first (the vocabulary is learned on training images)")
        return np.stack(
            [vlad(self.local_descriptors(im), self.centres) for im in check_images(images)]
        )

    def descriptors(self, images):
        raw = self.raw_descriptors(images)
        return raw if self.pca is None else self.pca.transform(raw)

    def distances(self, query_images, database_images):
        return pairwise_distances(
            self.descriptors(query_images), self.descriptors(database_images), "l2"
        )

    def fit(self, train_images, poses=None):
        """Vocabulary by k-means on a sample of the training RootSIFTs, then PCA whitening
        on the training VLADs."""
        c = self.config
        images = [im for ims, _ in sequences(train_images) for im in ims]
        rng = np.random.default_rng(c.seed)
        per_image = max(1, c.kmeans_descriptors // len(images))
        local = []
        for im in images:
            d = self.local_descriptors(im)
            local.append(d[rng.choice(len(d), min(per_image, len(d)), replace=False)])
        local = np.ascontiguousarray(np.concatenate(local), np.float32)
        if len(local) < c.vocabulary:
            raise EvalError(
                f"densevlad: {len(local)} training descriptors for {c.vocabulary} words"
            )
        km = faiss.Kmeans(128, c.vocabulary, niter=50, seed=c.seed, min_points_per_centroid=1)
        km.train(local)
        self.centres = km.centroids / np.linalg.norm(km.centroids, axis=1, keepdims=True)
        self.pca = None
        if c.pca_dim is not None:
            self.pca = PCA(c.pca_dim, whiten=True, center=False).fit(self.raw_descriptors(images))
        return self
