"""SeqSLAM (Milford & Wyeth, ICRA 2012) as OpenSeqSLAM implements it (Suenderhauf 2013,
`doPreprocessing.m`, `patchNormalize.m`, `doDifferenceMatrix.m`, `doContrastEnhancement.m`,
`doFindMatches.m`). Stage functions take and return the same
matrices as the MATLAB code: images are columns (column-major `img(:)`), D and DD are
(reference x query).

Differences from MATLAB that remain: resizing uses OpenCV's Lanczos-4 (MATLAB: lanczos3).
`distances` turns the trajectory scores into a (query x database) matrix: entry [q, r] is the
best trajectory score of query q whose centre is reference r (r = s + ds/2, as OpenSeqSLAM
reports the match); places SeqSLAM cannot score (the first and last ds/2 queries, the first
ds/2 references, trajectories running off the database) are +inf, never retrieved.
"""

from dataclasses import dataclass

import cv2
import faiss
import numpy as np

from core.config import from_dict, ranged
from core.errors import ConfigError

from .images import check_images, gray


@dataclass
class SeqSLAMConfig:
    size: tuple[int, int] = ranged((32, 64), 8, 4096)  # (h, w) after downsampling
    side_length: int = ranged(
        8, 2, 256
    )  # patch normalisation block (a standard deviation of its pixels)
    contrast_r: int = ranged(10, 2, 10**4)  # local contrast enhancement window (rows +-R/2)
    ds: int = ranged(10, 1, 10**4)  # sequence length (the protocol uses 40 and 80 at 0.5 m)
    vmin: float = ranged(0.8, 0.0, 10.0)  # and at most vmax
    vmax: float = ranged(1.2, 0.0, 10.0)
    r_window: int = ranged(10, 0, 10**4)  # exclusion window of the second-best score


def _matlab_round(x):
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def patch_normalize(img, side=8):
    """patchNormalize.m, mode 1: each full side x side block becomes 127 + round((p - mean) / std)
    (std with N-1), written into uint8 (saturating; a constant block gives NaN, stored as 0)."""
    img = np.asarray(img, np.float64)
    out = np.zeros(img.shape, np.uint8)
    h, w = (img.shape[0] // side) * side, (img.shape[1] // side) * side
    out[h:, :] = img[h:, :].astype(np.uint8)  # MATLAB leaves incomplete blocks as they were
    out[:, w:] = img[:, w:].astype(np.uint8)
    blocks = img[:h, :w].reshape(h // side, side, w // side, side)
    mean = blocks.mean(axis=(1, 3), keepdims=True)
    std = blocks.std(axis=(1, 3), ddof=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = 127 + _matlab_round((blocks - mean) / std)
    v = np.where(np.isnan(v), 0, np.clip(v, 0, 255))
    out[:h, :w] = v.reshape(h, w).astype(np.uint8)
    return out


def preprocess(images, size=(32, 64), side=8):
    """(pixels x N) float32 columns: grey, resized to `size` (h, w), patch-normalised, `img(:)`."""
    cols = []
    for im in check_images(images):
        g = cv2.resize(gray(im), (size[1], size[0]), interpolation=cv2.INTER_LANCZOS4)
        cols.append(patch_normalize(g, side).flatten(order="F"))
    return np.stack(cols, 1).astype(np.float32)


def difference_matrix(reference, query):
    """doDifferenceMatrix.m: D(i, j) = sum_p |A(p, i) - B(p, j)| / n, n = number of references.
    Summed by faiss in float32, exact for uint8 pixel values (sums stay below 2^24)."""
    a, b = np.asarray(reference, np.float32), np.asarray(query, np.float32)
    d = faiss.pairwise_distances(
        np.ascontiguousarray(a.T), np.ascontiguousarray(b.T), faiss.METRIC_L1
    )
    return d.astype(np.float64) / a.shape[1]


def contrast_enhance(D, R=10):
    """doContrastEnhancement.m: each row normalised by mean and std (N-1) of the rows within
    +-R/2 (column-wise), then shifted so that the minimum is 0."""
    D = np.asarray(D, np.float64)
    n = D.shape[0]
    DD = np.empty_like(D)
    for i in range(n):
        v = D[max(0, i - R // 2) : min(n, i + R // 2 + 1)]
        DD[i] = (D[i] - v.mean(0)) / v.std(0, ddof=1)
    return DD - DD.min()


def velocities(ds, vmin, vmax):
    """MATLAB's `move = vmin*ds : vmax*ds; v = move/ds` (integer steps from vmin*ds)."""
    lo, hi = vmin * ds, vmax * ds
    return (lo + np.arange(int(np.floor(hi - lo + 1e-9)) + 1)) / ds


def trajectory_scores(DD, ds, vmin=0.8, vmax=1.2):
    """score[s, N] = min over velocities v of sum_k DD[s + floor(k v), N - ds/2 + k], k = 0..ds,
    with an inf row past the last reference (doFindMatches.m, 0-based s and N). Queries
    N < ds/2 or N >= m - ds/2 are NaN, as in OpenSeqSLAM."""
    DD = np.asarray(DD, np.float32)  # MATLAB works in single precision too
    n, m = DD.shape
    half = ds // 2
    pad = np.vstack([DD, np.full((ds * 2 + 2, m), np.inf, np.float32)])  # rows past n read inf
    score = np.full((n, m), np.nan)
    q = m - 2 * half  # queries with a full window: N = half .. m-half-1
    if q <= 0:
        return score
    best = np.full((n, q), np.inf, np.float32)
    total = np.empty((n, q), np.float32)
    for v in velocities(ds, vmin, vmax):
        offsets = np.floor(np.arange(ds + 1) * v).astype(int)
        total[:] = 0
        for k, o in enumerate(offsets):  # column N - half + k of every query N at once
            np.add(total, pad[o : o + n, k : k + q], out=total)
        np.minimum(best, total, out=best)
    score[:, half : m - half] = best
    return score


def find_matches(score, ds, r_window=10):
    """OpenSeqSLAM's matches: (N x 2) array of [matched reference (0-based), ratio of the best
    score to the best outside +-r_window/2 of it] per query; smaller ratio is a stronger match;
    NaN rows where no trajectory fits."""
    n, m = score.shape
    out = np.full((m, 2), np.nan)
    for N in range(m):
        s = score[:, N]
        if np.isnan(s).all():
            continue
        i = int(np.argmin(s))
        outside = np.ones(n, bool)
        outside[max(0, i - r_window // 2) : i + r_window // 2 + 1] = False
        second = s[outside].min() if outside.any() else np.inf
        out[N] = i + ds // 2, s[i] / second
    return out


class SeqSLAM:
    """SeqSLAM; parameters as SeqSLAMConfig (ds: sequence length in frames)."""

    metric = "seqslam"

    def __init__(self, **params):
        self.config = from_dict(
            SeqSLAMConfig, params, "seqslam"
        )  # unknown keys, wrong types: ConfigError
        c = self.config
        self.ds = c.ds + c.ds % 2  # OpenSeqSLAM forces ds even
        if c.vmin > c.vmax:
            raise ConfigError(f"seqslam: vmin {c.vmin} is above vmax {c.vmax}: no velocity to try")

    def fit(self, train_images, poses=None):
        return self  # nothing is learned

    def features(self, images):
        """Preprocessed image columns (pixels x N)."""
        return preprocess(images, self.config.size, self.config.side_length)

    def scores(self, query_images, database_images):
        return self._scores(self.features(query_images), self.features(database_images))

    def _scores(self, fq, fd):
        DD = contrast_enhance(difference_matrix(fd, fq), self.config.contrast_r)
        return trajectory_scores(DD, self.ds, self.config.vmin, self.config.vmax)

    def distances(self, query_images, database_images):
        return self.distances_from_features(
            self.features(query_images), self.features(database_images)
        )

    def distances_from_features(self, fq, fd):
        """`distances` on what `features` gave (the protocol computes those once per traversal)."""
        score = self._scores(fq, fd)  # (reference x query)
        n, m = score.shape
        half = self.ds // 2
        out = np.full((m, n), np.inf)
        valid = ~np.isnan(score).all(0)
        if n > half:
            out[np.ix_(valid, np.arange(half, n))] = score[: n - half][:, valid].T
        return out

    def match(self, query_images, database_images):
        """OpenSeqSLAM's output: per query [matched reference, ratio] (see find_matches)."""
        return find_matches(
            self.scores(query_images, database_images), self.ds, self.config.r_window
        )
