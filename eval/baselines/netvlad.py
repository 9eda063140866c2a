"""NetVLAD (Arandjelovic et al., CVPR 2016) as pytorch-NetVlad builds it:
VGG16 conv5_3 (no ReLU), NetVLAD layer K = 64 with soft assignment (vlad v1: conv weight
alpha * c_k / |c_k|, no bias), intra-normalisation and L2; centroids by k-means on training
conv5 descriptors; triplet training on our training traversals with the project's pairs
(learning.pairs: positive < 5 m and < 30 deg, negative > 20 m); PCA whitening to `pca_dim`.

No pretrained weights can be downloaded here: without `weights` the backbone starts from a
Kaiming initialisation and is trained whole ("auto" -> all layers); with a user-supplied
pytorch-NetVlad checkpoint (`checkpoint.pth.tar`, Pitts30k format: state_dict keys
`encoder.<i>.*`, `pool.conv.weight`, `pool.centroids`, optionally Patch-NetVLAD's
`WPCA.0.weight/bias`, used when its output size equals `pca_dim`) the layers are loaded and
only conv5 is fine-tuned, as in the paper.
"""

import argparse
from dataclasses import dataclass
from pathlib import Path

import faiss
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from core.config import COUNT_MAX, SEED_MAX, choice, from_dict, ranged
from core.errors import DataError, EvalError
from learning.pairs import PairIndex  # the same ground-truth pairs as our descriptors
from learning.pca import PCA
from learning.precision import PRECISIONS

from ..metrics import pairwise_distances
from .images import check_images, sequences
from .vgg import conv5_parameters, forward, set_precision, to_tensor, vgg16_features


@dataclass
class NetVLADConfig:
    image_size: tuple[int, int] = ranged((240, 320), 32, 4096)  # (h, w) the network sees
    num_clusters: int = ranged(64, 1, 1024)
    pca_dim: int | None = ranged(256, 1, 65536)  # None: the raw K*512 descriptor
    weights: str | None = None  # pytorch-NetVlad checkpoint.pth.tar
    trainable: str = choice("auto", "auto", "conv5", "all", "none")
    iterations: int = ranged(200, 0, COUNT_MAX)  # training triplets batches (0: k-means + PCA only)
    batch_size: int = ranged(4, 1, 1024)  # triplets per step
    num_negatives: int = ranged(4, 1, 1000)  # negatives per triplet (hardest one used)
    lr: float = ranged(1e-4, 0.0, 10.0, open_lo=True)
    margin: float = ranged(
        0.1**0.5, 0.0, 100.0, open_lo=True
    )  # pytorch-NetVlad's TripletMarginLoss margin
    kmeans_descriptors: int = ranged(50_000, 1, COUNT_MAX)  # conv5 descriptors for the centroids
    batch: int = ranged(8, 1, 4096)  # images per forward pass when describing
    seed: int = ranged(0, 0, SEED_MAX)
    precision: str = choice("auto", *PRECISIONS)  # learning.precision


class NetVLADLayer(nn.Module):
    """pytorch-NetVlad's NetVLAD (vlad v1): parameter names `conv`, `centroids` as there."""

    def __init__(self, num_clusters=64, dim=512):
        super().__init__()
        self.conv = nn.Conv2d(dim, num_clusters, 1, bias=False)
        self.centroids = nn.Parameter(torch.rand(num_clusters, dim))

    def init_params(self, centroids, descriptors):
        """Centroids and alpha from k-means centres and (L2-normalised) training descriptors."""
        c = centroids / np.linalg.norm(centroids, axis=1, keepdims=True)
        dots = descriptors @ c.T
        dots.sort(axis=1)
        alpha = -np.log(0.01) / np.mean(dots[:, -1] - dots[:, -2])
        self.centroids.data = torch.from_numpy(centroids).float()
        self.conv.weight.data = torch.from_numpy(alpha * c).float()[:, :, None, None]

    def forward(self, x):
        n, d = x.shape[:2]
        x = F.normalize(x, p=2, dim=1)
        a = F.softmax(self.conv(x).view(n, -1, x.shape[2] * x.shape[3]), dim=1)  # N x K x P
        x = x.view(n, d, -1)
        # V_k = sum_i a_k(x_i) x_i - c_k sum_i a_k(x_i)
        v = torch.bmm(a, x.transpose(1, 2)) - a.sum(2, keepdim=True) * self.centroids[None]
        v = F.normalize(v, p=2, dim=2)
        return F.normalize(v.reshape(n, -1), p=2, dim=1)


class NetVLADNet(nn.Module):
    def __init__(self, num_clusters=64):
        super().__init__()
        self.encoder = vgg16_features()
        self.pool = NetVLADLayer(num_clusters)

    def forward(self, x):
        return self.pool(self.encoder(x))


def load_checkpoint(path):
    """state_dict of a pytorch-NetVlad checkpoint (or a bare state_dict), 'module.' stripped."""
    path = Path(path)
    if not path.is_file():
        raise DataError(path, "NetVLAD weights file not found")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise DataError(path, f"not a readable torch checkpoint: {e}") from None
    state = ckpt.get("state_dict", ckpt) if isinstance(ckpt, dict) else None
    if not isinstance(state, dict) or "pool.centroids" not in {
        k.removeprefix("module.") for k in state
    }:
        raise DataError(
            path, "not a pytorch-NetVlad checkpoint (no state_dict with pool.centroids)"
        )
    return {k.removeprefix("module."): v for k, v in state.items()}


class NetVLAD:
    """NetVLAD baseline; parameters as NetVLADConfig. Distances are L2 (as pytorch-NetVlad)."""

    metric = "l2"

    def __init__(self, **params):
        self.config = from_dict(
            NetVLADConfig, params, "netvlad"
        )  # unknown keys, wrong types: ConfigError
        c = self.config
        torch.manual_seed(c.seed)
        self.net = NetVLADNet(c.num_clusters)
        self.pca = self._wpca = None
        self._choice = None
        self.pretrained = False
        if c.weights:
            state = load_checkpoint(c.weights)
            wpca = {k: state.pop(k) for k in list(state) if k.startswith("WPCA.")}
            missing, unexpected = self.net.load_state_dict(state, strict=False)
            if missing or unexpected:
                raise DataError(
                    c.weights,
                    f"state_dict does not fit VGG16+NetVLAD: missing {missing}, "
                    f"unexpected {unexpected}",
                )
            self.pretrained = True
            if wpca:  # Patch-NetVLAD's PCA-whitening conv: y = W x + b, then L2
                self._wpca = _ConvPCA(wpca["WPCA.0.weight"], wpca["WPCA.0.bias"])

    # -- descriptors -------------------------------------------------------------------------
    @property
    def choice(self):
        """The precision the network runs in (learning.precision.Choice), decided on first use."""
        if self._choice is None:
            c = self.config
            self._choice = set_precision(c.precision, self.net, c.image_size, c.batch, "netvlad")
        return self._choice

    @torch.inference_mode()
    def _forward(self, images, fn):
        self.net.eval()
        p = self.choice.precision
        out = [
            forward(
                fn, to_tensor(images[i : i + self.config.batch], self.config.image_size), p
            ).numpy()
            for i in range(0, len(images), self.config.batch)
        ]
        return np.concatenate(out).astype(np.float32)

    def raw_descriptors(self, images):
        """(N x K*512) NetVLAD vectors before PCA."""
        return self._forward(check_images(images), self.net)

    def descriptors(self, images):
        """(N x pca_dim) final descriptors (raw ones where pca_dim is None)."""
        raw = self.raw_descriptors(images)
        if self.config.pca_dim is None:
            return raw
        if self.pca is None:
            raise EvalError("netvlad: fit() first (PCA whitening is learned on training images)")
        return self.pca.transform(raw)

    def distances(self, query_images, database_images):
        return pairwise_distances(
            self.descriptors(query_images), self.descriptors(database_images), "l2"
        )

    # -- training ----------------------------------------------------------------------------
    def fit(self, train_images, poses=None):
        """Centroids by k-means (unless pretrained), triplet training when poses are given and
        iterations > 0, then PCA whitening on the training descriptors."""
        c = self.config
        seqs = sequences(train_images, poses)
        images = [im for ims, _ in seqs for im in ims]
        rng = np.random.default_rng(c.seed)
        if not self.pretrained:
            self._init_centroids(images, rng)
        if c.iterations > 0 and all(P is not None for _, P in seqs):
            self._train(seqs, rng)
        self.train_raw = self.raw_descriptors(images)  # kept for PCA at other dimensions
        if self._wpca is not None and self._wpca.dim == c.pca_dim:
            self.pca = self._wpca  # the checkpoint's own whitening
        elif c.pca_dim is not None:
            self.pca = PCA(c.pca_dim, whiten=True).fit(self.train_raw)
        return self

    def _init_centroids(self, images, rng):
        c = self.config
        feats = self._forward(images, lambda x: F.normalize(self.net.encoder(x), dim=1))
        per_image = max(1, c.kmeans_descriptors // len(images))
        desc = []
        for f in feats:  # D x h x w -> sample locations
            f = f.reshape(f.shape[0], -1).T
            desc.append(f[rng.choice(len(f), min(per_image, len(f)), replace=False)])
        desc = np.ascontiguousarray(np.concatenate(desc), np.float32)
        if len(desc) < c.num_clusters:
            raise EvalError(
                f"netvlad: {len(desc)} conv5 descriptors for {c.num_clusters} clusters; "
                "use more or larger training images"
            )
        km = faiss.Kmeans(
            desc.shape[1], c.num_clusters, niter=100, seed=c.seed, min_points_per_centroid=1
        )
        km.train(desc)
        self.net.pool.init_params(km.centroids, desc)

    def _train(self, seqs, rng):
        c = self.config
        images = [im for ims, _ in seqs for im in ims]
        poses = np.concatenate([P for _, P in seqs])
        groups = np.concatenate([np.full(len(ims), k) for k, (ims, _) in enumerate(seqs)])
        pairs = PairIndex(poses, groups)
        if len(pairs.anchors) == 0:
            raise EvalError("netvlad: no positive pair (< 5 m, < 30 deg) in the training images")
        trainable = (
            c.trainable if c.trainable != "auto" else ("conv5" if self.pretrained else "all")
        )
        params = {
            "conv5": conv5_parameters(self.net.encoder) + list(self.net.pool.parameters()),
            "all": list(self.net.parameters()),
            "none": list(self.net.pool.parameters()),
        }[trainable]
        for p in self.net.parameters():
            p.requires_grad_(False)
        for p in params:
            p.requires_grad_(True)
        opt = torch.optim.Adam(params, lr=c.lr)
        loss_fn = nn.TripletMarginLoss(margin=c.margin, p=2, reduction="mean")
        self.net.train()
        for _ in range(c.iterations):
            ap, neg = self._triplets(pairs, rng, c.batch_size, c.num_negatives)
            ids = np.concatenate([ap.ravel(), neg.ravel()])
            uniq, inv = np.unique(ids, return_inverse=True)
            desc = forward(
                self.net, to_tensor([images[i] for i in uniq], c.image_size), self.choice.precision
            )
            d = desc[torch.from_numpy(inv)]
            a, p = d[0 : 2 * c.batch_size : 2], d[1 : 2 * c.batch_size : 2]
            n = d[2 * c.batch_size :].view(c.batch_size, c.num_negatives, -1)
            # hardest of the sampled negatives per triplet (pytorch-NetVlad mines them likewise)
            hardest = (a[:, None] - n).norm(dim=2).argmin(1)
            loss = loss_fn(a, p, n[torch.arange(c.batch_size), hardest])
            opt.zero_grad()
            loss.backward()
            opt.step()
        self.net.eval()

    @staticmethod
    def _triplets(pairs, rng, count, num_negatives):
        """`count` (anchor, positive) pairs with `num_negatives` negatives each; anchors with
        too few places > 20 m away (the ends of a short route) are redrawn."""
        ap, neg = [], []
        for _ in range(100 * count):
            a, p = pairs.random_positives(rng, 1)[0]
            j = rng.integers(0, len(pairs), 8 * num_negatives)
            j = j[pairs.labels(np.full(len(j), a), j) < 0]
            if len(j) >= num_negatives:
                ap.append((a, p))
                neg.append(j[:num_negatives])
                if len(ap) == count:
                    return np.asarray(ap), np.asarray(neg)
        raise EvalError("netvlad: too few negatives (> 20 m apart) in the training images")


class _ConvPCA:
    """Patch-NetVLAD's WPCA layer from a checkpoint: a 1x1 conv (out x in x 1 x 1) and bias."""

    def __init__(self, weight, bias):
        self.W = weight.reshape(weight.shape[0], -1).numpy().T.astype(np.float64)
        self.b = bias.numpy().astype(np.float64)
        self.dim = len(self.b)

    def transform(self, x):
        y = np.asarray(x, np.float64) @ self.W + self.b
        return (y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)).astype(np.float32)
