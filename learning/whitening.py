"""PCA-whitening of the descriptors, fitted on the training samples after training.

The raw descriptors (global average pooling of ReLU features, concatenated) are dominated by a
few correlated, high-variance dimensions: their L1 distances return the same few database frames
for many queries. Whitened with the training set's statistics (centred, decorrelated, unit
variance, L2-normalised; eval.pca, the same as NetVLAD's PCA-whitening) the same network gave
76.4 -> 92.2 % Recall@1 and mAP 0.47 -> 0.68 on the demo's test pairs (BENCHMARKS.md). It keeps
every dimension; it is stored in model.pt ("whitening", per stage) and applied by describe.
"""

import numpy as np
import torch

from . import precision

# eigenvalue floor (a fraction of their mean): dead ReLU channels have no variance on the
# training set, and a direction barely used there must not dominate a test frame's distances
SHRINK = 0.01


def fit(model, samples, device, config, choice="fp32", log=print, ranks=None):
    """{"mean", "W"} (float32 tensors: model.pt then loads with weights_only) from the
    descriptors of up to config.whiten_samples training samples (evenly spaced), or None (with a
    log line) when there are not more samples than dimensions."""
    from eval.pca import PCA

    from .distributed import Ranks
    from .train import describe_samples

    n = min(len(samples), config.whiten_samples)
    if n <= model.dim:
        log(f"whitening: skipped ({n} training samples for {model.dim} dimensions)")
        return None
    idx = np.unique(np.linspace(0, len(samples) - 1, n).astype(np.int64))
    was = model.training
    model.eval()
    desc = describe_samples(
        model, samples, idx, device, amp=precision.autocast(choice, device), ranks=ranks or Ranks()
    ).numpy()
    model.train(was)
    pca = PCA(model.dim, whiten=True, shrink=SHRINK).fit(desc)
    return {
        "mean": torch.from_numpy(pca.mean.astype(np.float32)),
        "W": torch.from_numpy(pca.W.astype(np.float32)),
        "samples": int(len(idx)),
    }


def apply(whitening, desc):
    """Whitened, L2-normalised descriptors (N, D) float32; `desc` unchanged when None. `whitening`:
    fit()'s, or an older run's (numpy arrays)."""
    if whitening is None:
        return desc
    y = (np.asarray(desc, np.float64) - np.asarray(whitening["mean"], np.float64)) @ np.asarray(
        whitening["W"], np.float64
    )
    return (y / np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)).astype(np.float32)
