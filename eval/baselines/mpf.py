"""Multi-Process Fusion (Hausler, Jacobson, Milford, RA-L 2019) after the authors' MATLAB
(`Multi_Process_Fusion_Run.m`, `viterbi_Smart_Dynamic_Features.m`, `findWorstID.m`).
Four image processing methods give one distance per (query, database)
pair each: CNN (conv5 maxima over the map and its quadrants, cosine), CNN-Dist (mean distance
between the positions of each channel's maximum), HOG (cosine) and patch-normalised SAD. Each
becomes an observation O = (max d - d) / (max d - min d) - eps (O < 0.5 -> eps); per query the
least consistent method is dropped (findWorstID) and the log-observations of the last 20 queries
are decoded by Viterbi with forward-only transitions (0..5 states per step, else 0.001).

Deviations: the CNN is this project's VGG16 conv5_3 (Kaiming-initialised, or the encoder of a
user-supplied pytorch-NetVlad checkpoint via `weights`): HybridNet / VGG16-Places365 weights
cannot be downloaded here. Viterbi runs in float64 instead of int16 x 1000. HOG is written
here (OpenCV 5 has none) with orientation but no spatial interpolation of the votes. The optional
running z-score of the CNN features is not implemented.
`distances` returns, per query, minus the final Viterbi log-score of every database state
divided by the decoded length (smaller is closer; its row minimum is MPF's match); `match`
gives MPF's own (match id, quality) with quality smaller = more confident.
"""

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from core.config import SEED_MAX, choice, from_dict, ranged
from core.errors import ConfigError, EvalError
from learning.precision import PRECISIONS

from .images import check_images, gray
from .netvlad import load_checkpoint
from .vgg import forward, set_precision, to_tensor, vgg16_features

METHODS = ("cnn", "cnn_dist", "hog", "sad")  # order = tie-break order of findWorstID


@dataclass
class MPFConfig:
    cnn_size: tuple[int, int] = ranged((227, 227), 32, 4096)
    weights: str | None = None  # pytorch-NetVlad checkpoint whose encoder to use
    hog_size: tuple[int, int] = ranged((320, 640), 8, 4096)  # (h, w)
    hog_cell: int = ranged(32, 1, 1024)
    sad_size: tuple[int, int] = ranged((32, 64), 8, 4096)
    sad_patch: int = ranged(8, 1, 256)
    crop_bottom: int = ranged(0, 0, 4096)  # px removed at the bottom (Oxford: 140)
    epsilon: float = ranged(0.001, 0.0, 1.0, open_lo=True)  # observations are logged
    obs_threshold: float = ranged(0.5, 0.0, 1.0)
    r_window: int = ranged(20, 0, 10**4)
    max_seq_length: int = ranged(20, 1, 10**4)
    min_seq_length: int = ranged(5, 1, 10**4)
    qt: float = ranged(0.1, 0.0, 100.0)
    max_velocity: int = ranged(5, 0, 1000)  # states per step (min velocity 0)
    low_prob: float = ranged(
        0.001, 0.0, 1.0, open_lo=True
    )  # transition probability outside the velocity range
    batch: int = ranged(8, 1, 4096)
    seed: int = ranged(0, 0, SEED_MAX)
    precision: str = choice("auto", *PRECISIONS)  # for the CNN (learning.precision)


def patch_normalize_minmax(img, side=8):
    """patchNormalizeHMM, mode 0: each block stretched to 0..255 (flat blocks become 0)."""
    img = np.asarray(img, np.float64)
    h, w = (img.shape[0] // side) * side, (img.shape[1] // side) * side
    b = img[:h, :w].reshape(h // side, side, w // side, side)
    lo, hi = b.min(axis=(1, 3), keepdims=True), b.max(axis=(1, 3), keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.round(255.0 / (hi - lo) * (b - lo))
    return np.nan_to_num(v, nan=0.0).reshape(h, w)


def hog(gray_img, cell=32, bins=9):
    """HOG (Dalal & Triggs; MATLAB extractHOGFeatures defaults): centred gradients, unsigned
    orientations in `bins` bins (linear vote between neighbouring bins), cell histograms, 2 x 2
    cell blocks with a stride of one cell, L2-Hys normalised (clip 0.2). OpenCV 5 has no HOG."""
    g = np.asarray(gray_img, np.float64)
    gx, gy = np.zeros_like(g), np.zeros_like(g)
    gx[:, 1:-1], gy[1:-1] = g[:, 2:] - g[:, :-2], g[2:] - g[:-2]
    mag = np.hypot(gx, gy)
    ang = np.degrees(np.arctan2(gy, gx)) % 180.0
    pos = ang / (180.0 / bins) - 0.5
    lo = np.floor(pos).astype(int)
    frac = pos - lo
    ch, cw = g.shape[0] // cell, g.shape[1] // cell
    hist = np.zeros((ch, cw, bins))
    cy, cx = np.mgrid[: ch * cell, : cw * cell] // cell
    for b, wgt in ((lo % bins, 1 - frac), ((lo + 1) % bins, frac)):
        np.add.at(
            hist, (cy, cx, b[: ch * cell, : cw * cell]), (mag * wgt)[: ch * cell, : cw * cell]
        )
    blocks = np.concatenate([hist[:-1, :-1], hist[:-1, 1:], hist[1:, :-1], hist[1:, 1:]], axis=2)
    blocks = blocks / np.sqrt((blocks**2).sum(2, keepdims=True) + 1e-12)
    blocks = np.minimum(blocks, 0.2)
    blocks = blocks / np.sqrt((blocks**2).sum(2, keepdims=True) + 1e-12)
    return blocks.ravel().astype(np.float32)


def observations(d, epsilon=0.001, threshold=0.5):
    """Per query (row): O = (max d - d) / (max d - min d) - eps, values below `threshold` -> eps."""
    d = np.asarray(d, np.float64)
    lo, hi = d.min(1, keepdims=True), d.max(1, keepdims=True)
    o = (hi - d) / np.where(hi > lo, hi - lo, 1.0) - epsilon
    return np.where(o < threshold, epsilon, o)


def select_methods(obs_row, r_window):
    """findWorstID for one query: indices of the methods to fuse (all, or all but the worst)."""
    best = np.array([int(np.argmax(o)) for o in obs_row])
    m = len(best)
    agree = (np.abs(best[:, None] - best[None, :]) <= r_window) & ~np.eye(m, dtype=bool)
    counts = agree.sum(1)
    if (counts == 0).all() or (counts == m - 1).all():
        return list(range(m))
    lead = int(np.argmax(counts))  # ties go to the earlier method
    others = [k for k in range(m) if k != lead]
    worst = min(others, key=lambda k: obs_row[k][best[lead]])
    return [k for k in range(m) if k != worst]


def _outside_max(x, centre, r):
    mask = np.ones(len(x), bool)
    mask[max(0, centre - r) : centre + r + 1] = False
    return x[mask].max() if mask.any() else -np.inf


def viterbi(logobs, max_velocity=5, low_prob=0.001):
    """Viterbi over states (database frames) for observations (T x B) in log domain with
    T(j, k) = 1 if 0 <= k - j <= max_velocity else low_prob. Returns (delta (T x B), path)."""
    T, B = logobs.shape
    low = np.log(low_prob)
    delta = np.empty((T, B))
    back = np.empty((T, B), np.int64)
    delta[0] = logobs[0]
    for t in range(1, T):
        prev = delta[t - 1]
        best, arg = np.full(B, -np.inf), np.zeros(B, np.int64)
        for v in range(max_velocity + 1):  # predecessor j = k - v
            cand = np.full(B, -np.inf)
            cand[v:] = prev[: B - v]
            better = cand > best
            best[better], arg[better] = cand[better], (np.arange(B) - v)[better]
        j = int(np.argmax(prev))
        jump = prev[j] + low > best
        best[jump], arg[jump] = prev[j] + low, j
        delta[t] = best + logobs[t]
        back[t] = arg
    path = np.empty(T, np.int64)
    path[-1] = int(np.argmax(delta[-1]))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return delta, path


class MultiProcessFusion:
    """Multi-Process Fusion; parameters as MPFConfig."""

    metric = "mpf"

    def __init__(self, **params):
        self.config = from_dict(MPFConfig, params, "mpf")  # unknown keys, wrong types: ConfigError
        c = self.config
        torch.manual_seed(c.seed)
        self.cnn = vgg16_features(conv5_relu=True).eval()
        if c.weights:
            enc = {
                k.removeprefix("encoder."): v
                for k, v in load_checkpoint(c.weights).items()
                if k.startswith("encoder.")
            }
            self.cnn.load_state_dict(enc)
        self._choice = None

    def fit(self, train_images, poses=None):
        return self  # nothing is learned (the CNN is used as it is)

    @property
    def choice(self):
        """The precision the CNN runs in (learning.precision.Choice), decided on first use."""
        if self._choice is None:
            c = self.config
            self._choice = set_precision(c.precision, self.cnn, c.cnn_size, c.batch, "mpf")
        return self._choice

    # -- the four processes ------------------------------------------------------------------
    def features(self, images):
        """{method: per-image features} for a sequence of images."""
        c = self.config
        ims = [np.asarray(im) for im in check_images(images)]
        if any(c.crop_bottom >= im.shape[0] for im in ims):
            raise ConfigError(f"mpf.crop_bottom {c.crop_bottom} cuts all rows of an image")
        ims = [im[: im.shape[0] - c.crop_bottom] for im in ims]
        cnn, pos = [], []
        with torch.inference_mode():
            for i in range(0, len(ims), c.batch):
                f = forward(
                    self.cnn, to_tensor(ims[i : i + c.batch], c.cnn_size), self.choice.precision
                )  # N x C x h x w
                n, ch, hh, ww = f.shape
                quads = [
                    f[:, :, : hh // 2, : ww // 2],
                    f[:, :, : hh // 2, ww // 2 :],
                    f[:, :, hh // 2 :, : ww // 2],
                    f[:, :, hh // 2 :, ww // 2 :],
                ]
                cnn.append(torch.cat([f.amax((2, 3))] + [q.amax((2, 3)) for q in quads], 1).numpy())
                arg = f.reshape(n, ch, -1).argmax(2).numpy()
                pos.append(np.stack([arg // ww, arg % ww], -1).astype(np.float32))
        hogs = np.stack([hog(cv2.resize(gray(im), c.hog_size[::-1]), c.hog_cell) for im in ims])
        sad = np.stack(
            [
                patch_normalize_minmax(
                    cv2.resize(gray(im), c.sad_size[::-1], interpolation=cv2.INTER_AREA),
                    c.sad_patch,
                ).ravel()
                for im in ims
            ]
        ).astype(np.float32)
        return {
            "cnn": np.concatenate(cnn),
            "cnn_dist": np.concatenate(pos),
            "hog": hogs,
            "sad": sad,
        }

    @staticmethod
    def method_distances(fq, fd):
        """{method: (Q x B) distance} between query and database features."""

        def cosine(a, b):
            a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
            b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
            return 1.0 - a @ b.T

        pq, pd = fq["cnn_dist"], fd["cnn_dist"]
        cd = np.stack([np.linalg.norm(p[None] - pd, axis=2).mean(1) for p in pq])
        sad = np.stack([np.abs(s[None] - fd["sad"]).mean(1) for s in fq["sad"]])
        return {
            "cnn": cosine(fq["cnn"], fd["cnn"]),
            "cnn_dist": cd,
            "hog": cosine(fq["hog"], fd["hog"]),
            "sad": sad,
        }

    # -- fusion and sequence decoding --------------------------------------------------------
    def decode(self, query_images, database_images):
        """Per query: (final Viterbi log-scores (B,), decoded length, match id, quality)."""
        return self.decode_features(self.features(query_images), self.features(database_images))

    def decode_features(self, fq, fd):
        c = self.config
        obs = [
            observations(d, c.epsilon, c.obs_threshold)
            for d in self.method_distances(fq, fd).values()
        ]
        logobs = np.log(np.stack(obs))  # methods x Q x B
        out = []
        for i in range(logobs.shape[1]):
            kept = select_methods([o[i] for o in obs], c.r_window)
            window = logobs[kept, max(0, i - c.max_seq_length + 1) : i + 1].sum(0)  # tau x B
            start = self._sequence_start(window)
            delta, path = viterbi(window[start:], c.max_velocity, c.low_prob)
            quality = np.mean(
                [delta[t, s] / _outside_max(delta[t], s, c.r_window) for t, s in enumerate(path)]
            )
            out.append((delta[-1], len(path), int(path[-1]), float(quality)))
        return out

    def _sequence_start(self, window):
        """qROC: start the sequence where frame quality improved most, if by more than qt."""
        c = self.config
        q = np.array(
            [row.max() / _outside_max(row, int(np.argmax(row)), c.r_window) for row in window]
        )
        last = len(q) - c.min_seq_length + 1
        if last < 2:
            return 0
        roc = q[1:last] - q[: last - 1]
        j = int(np.argmin(roc))
        return 0 if abs(roc[j]) < c.qt else j + 1

    def distances(self, query_images, database_images):
        return self.distances_from_features(
            self.features(query_images), self.features(database_images)
        )

    def distances_from_features(self, fq, fd):
        """`distances` on what `features` gave (the protocol computes those once per traversal)."""
        rows = [-score / length for score, length, _, _ in self.decode_features(fq, fd)]
        d = np.stack(rows)
        if not np.isfinite(d).all():
            raise EvalError("mpf: non-finite Viterbi scores")
        return d

    def match(self, query_images, database_images):
        """MPF's own output: (match ids (Q,), qualities (Q,)); smaller quality = more confident."""
        res = self.decode(query_images, database_images)
        return np.array([r[2] for r in res]), np.array([r[3] for r in res])
