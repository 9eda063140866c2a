"""PCA-whitening of the descriptors, fitted on the training samples after training.

The raw descriptors (global average pooling of ReLU features, concatenated) are dominated by a
few correlated, high-variance dimensions: their L1 distances return the same few database frames
for many queries. Whitened with the training set's statistics (centred, decorrelated, unit
variance, L2-normalised; learning.pca, the same as NetVLAD's PCA-whitening) the same network
gave 76.4 -> 92.2 % Recall@1 and mAP 0.47 -> 0.68 on the demo's test pairs (BENCHMARKS.md). It
keeps every dimension; it is stored in model.pt ("whitening", per stage) and applied by describe.
"""

import logging

import numpy as np
import torch

from . import checkpoint, precision
from .config import stage_precision, stages_of
from .distributed import ONE_PROCESS
from .inference import describe_samples
from .networks import build_model
from .pca import PCA

logger = logging.getLogger(__name__)

# eigenvalue floor (a fraction of their mean): dead ReLU channels have no variance on the
# training set, and a direction barely used there must not dominate a test frame's distances
SHRINK = 0.01


def fit_stages(config, best, train, device, ranks=ONE_PROCESS, reused=()):
    """stage -> fit() of each trained stage's best model ("model": the final one, which
    describe uses without a stage), or {} when config.whiten is off."""
    if not config.whiten:
        return {}
    out = {}
    for stage, path in best.items():
        if stage in reused:  # its descriptors are read from that run
            continue
        ck = checkpoint.load(path, keys=("model", "model_kwargs"))
        model = build_model(**ck["model_kwargs"])
        model.load_state_dict(ck["model"])
        model.to(device)
        w = fit(model, train, device, config, stage_precision(config, stage), ranks)
        out["model" if stage == stages_of(config)[-1] else stage] = w
    logger.info(
        "whitening: fitted on "
        + ", ".join(f"{k} ({w['samples']} samples)" for k, w in out.items() if w)
        if any(out.values())
        else "whitening: none"
    )
    return out


def fit(model, samples, device, config, choice="fp32", ranks=ONE_PROCESS):
    """{"mean", "W"} (float32 tensors: model.pt then loads with weights_only) from the
    descriptors of up to config.whiten_samples training samples (evenly spaced), or None (with a
    log line) when there are not more samples than dimensions."""
    n = min(len(samples), config.whiten_samples)
    if n <= model.dim:
        logger.info(f"whitening: skipped ({n} training samples for {model.dim} dimensions)")
        return None
    idx = np.unique(np.linspace(0, len(samples) - 1, n).astype(np.int64))
    was = model.training
    model.eval()
    desc = describe_samples(
        model, samples, idx, device, amp=precision.autocast(choice, device), ranks=ranks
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
