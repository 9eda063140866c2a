"""Table IV: milliseconds per descriptor, one at a time and in batches, for our networks (each
run and stage, on inputs of the run's shapes) and the descriptor baselines (on test images)."""

import logging
import time
from pathlib import Path

import torch

from learning.descriptors import descriptor_fn, inference_precision, load_model
from learning.precision import random_inputs

logger = logging.getLogger(__name__)


def _ms_per_item(fn, items, repeats):
    fn()  # warm-up (allocations, oneDNN kernels)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1000.0 * (time.perf_counter() - t0) / repeats / items


def timings(config, sources, traversals, frames_of):
    """{"device", "rows": one per source of ours or descriptor baseline} on this machine's CPU."""
    rows = []
    for src in sources:
        if src.kind == "ours":
            rows.append(_ours(config, src))
        elif src.kind == "baseline":
            rows.append(_baseline(config, src, traversals, frames_of))
    for r in rows:
        logger.info(
            f"timing {r['descriptor']}: "
            + ", ".join(f"{k} {v:.1f}" for k, v in r.items() if k.endswith("_ms"))
        )
    return {"device": f"{torch.get_num_threads()} CPU threads", "rows": rows}


def _ours(config, src):
    """A run's network on random inputs of its shapes, in the precision it was evaluated in."""
    run, stage, b = Path(src.meta["run"]), src.meta["stage"], config.timing_batch
    if not (run / "model.pt").is_file():
        return {"descriptor": src.name, "note": "no model.pt in the run"}
    model, ck = load_model(run, stage)
    w, h = ck["data"]["image_size"]
    grid = ck.get("grid_shape")
    precision = (
        src.meta.get("precision")
        or inference_precision(model, ck, config.precision, "cpu", b).as_dict()
    )["precision"]
    fn = descriptor_fn(model, "cpu", precision)
    one, many = (random_inputs(model, (3, h, w), grid, n, "cpu") for n in (1, b))
    return {
        "descriptor": src.name,
        "precision": precision,
        "batch1_ms": _ms_per_item(lambda: fn(*one), 1, config.timing_repeats),
        "batched_ms": _ms_per_item(lambda: fn(*many), b, config.timing_repeats),
        "batch": b,
    }


def _baseline(config, src, traversals, frames_of):
    """A descriptor baseline on the first test images of the first traversal that has some."""
    base = src.meta["baseline"]
    name = next(n for n in frames_of if len(frames_of[n]))
    t = next(t for t in traversals if t.name == name)
    ims = [t.image(int(i)) for i in frames_of[name][: config.timing_batch]]
    row = {
        "descriptor": src.name,
        **({"precision": base.choice.precision} if hasattr(base, "choice") else {}),
        "batch1_ms": _ms_per_item(lambda: base.descriptors(ims[:1]), 1, config.timing_repeats),
    }
    if src.name == "NetVLAD":  # a batch is one forward pass; DenseVLAD has no batching
        base.config.batch = len(ims)
        row.update(
            batched_ms=_ms_per_item(lambda: base.descriptors(ims), len(ims), config.timing_repeats),
            batch=len(ims),
        )
    return row
