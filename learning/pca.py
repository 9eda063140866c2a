"""PCA (optionally whitened) to a target dimension: training whitens our descriptors with it
(learning.whitening), NetVLAD and DenseVLAD reduce theirs, the dimension study applies it to
both. Port of relja's MATLAB `pca` (via Patch-NetVLAD's `tools.pca`): eigenvectors of the
covariance, with the dual (Gram matrix) trick when the input dimension exceeds the number of
samples; W = U diag(1/sqrt(lambda + 1e-9)); output L2-normalised."""

import numpy as np

from core.errors import EvalError


class PCA:
    def __init__(self, dim, whiten=True, center=True, shrink=0.0):
        # shrink: added to every eigenvalue, as a fraction of their mean, so that directions of
        # (almost) no variance in the fitting set are not blown up when whitening
        self.dim, self.whiten, self.center, self.shrink = int(dim), whiten, center, shrink
        self.mean = self.W = None

    def fit(self, x):
        x = np.asarray(x, np.float64)
        n, d = x.shape
        rank = min(n - 1 if self.center else n, d)
        if self.dim > rank:
            raise EvalError(
                f"PCA to {self.dim} dimensions needs at least {self.dim + int(self.center)} "
                f"training descriptors of dimension >= {self.dim}; got {n} of dimension {d}"
            )
        self.mean = x.mean(0) if self.center else np.zeros(d)
        xc = x - self.mean
        if d > n:  # dual: eigenvectors of the n x n Gram matrix, mapped back
            lam, v = np.linalg.eigh(xc @ xc.T / n)
            order = np.argsort(lam)[::-1][: self.dim]
            lam, v = lam[order], v[:, order]
            u = xc.T @ v / np.sqrt(np.maximum(lam, 1e-12) * n)
        else:
            lam, u = np.linalg.eigh(xc.T @ xc / n)
            order = np.argsort(lam)[::-1][: self.dim]
            lam, u = lam[order], u[:, order]
        self.W = u / np.sqrt(lam + 1e-9 + self.shrink * max(lam.mean(), 0.0)) if self.whiten else u
        return self

    def transform(self, x):
        if self.W is None:
            raise EvalError("PCA.transform before fit")
        y = (np.asarray(x, np.float64) - self.mean) @ self.W
        return (y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)).astype(np.float32)
