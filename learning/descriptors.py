"""Descriptors of every frame of a traversal from a trained run (what evaluation consumes)."""

import contextlib
import logging
from pathlib import Path

import numpy as np
import torch

from core.config import from_dict
from core.errors import DataError
from core.files import read_npz, write_npz
from simworld.traversal import Traversal

from . import checkpoint, whitening
from . import precision as P
from .config import DataConfig
from .data import TraversalSamples
from .inference import padded
from .networks import build_model
from .sparse import SparseStructure

logger = logging.getLogger(__name__)

STAGES = ("appearance", "structure", "composite")


def load_model(run, stage=None, device="cpu", trust_run=False):
    """(model in eval mode, its checkpoint dict): RUN/model.pt, or RUN/<stage>/best.pt to get
    the branch networks a staged run trained alone (the appearance- / structure-only rows).
    trust_run=True also reads files holding pickled objects (learning.checkpoint)."""
    run = Path(run)
    if stage is not None and stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    with checkpoint.trusting(trust_run):
        final = checkpoint.load(run / "model.pt")
        ck = final if stage is None else checkpoint.load(checkpoint_path(run, stage))
    if not (isinstance(final, dict) and isinstance(final.get("data"), dict)):
        raise DataError(run / "model.pt", "not a run's model: no data settings")
    try:
        model = build_model(**ck["model_kwargs"])
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:  # another file's state, or damaged
        detail = " ".join(str(e).split())[:200]  # load_state_dict's message runs over many lines
        raise DataError(
            checkpoint_path(run, stage),
            f"not a model this version builds: {type(e).__name__}: {detail}",
        ) from None
    return model.to(device).eval(), {**final, **ck}


def checkpoint_path(run, stage=None):
    """The file load_model reads a stage's network from: RUN/model.pt, or RUN/<stage>/best.pt."""
    return Path(run) / "model.pt" if stage is None else Path(run) / stage / "best.pt"


def describe(
    run,
    traversal,
    stage=None,
    out=None,
    batch=16,
    device=None,
    precision="auto",
    sparse=False,
    compile=False,
    models=None,
    frames=None,
    whiten=True,
    trust_run=False,
):
    """Descriptors of every frame of `traversal` (a path or a simworld Traversal; `models`: the
    SDK's models/ folder for a real RobotCar path) with the model of `run`; written atomically
    to `out` (default RUN/descriptors/<traversal name>[.<stage>].npz, arrays `timestamps` int64
    (N,) and `descriptors` float32 (N, D)) and returned as (timestamps, descriptors). precision
    "bf16" runs the convolutions in bfloat16 with channels-last layouts (AMX through oneDNN on
    a CPU that has it: about 3x faster; descriptors still float32, within about 1 % of fp32);
    "auto" (default) takes bf16 only where the device has it natively and it measures faster
    (learning.precision). sparse=True computes the structure branch's first layers on the
    occupied voxels only (learning.sparse; exact; faster only for grids well under 1 %
    occupied, see BENCHMARKS.md). compile=True torch.compiles the branches (see
    descriptor_fn; batches are padded to one shape so that it compiles once). `frames`: indices
    of the frames to describe (default all; the file then holds only theirs). The descriptors
    are PCA-whitened when the run fitted a whitening (learning.whitening); whiten=False gives
    the network's raw output. trust_run=True also reads a run whose files hold pickled objects
    (an older structvpr's; learning.checkpoint)."""
    t = traversal if isinstance(traversal, Traversal) else Traversal.open(traversal, models)
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    model, ck = load_model(run, stage, device, trust_run)
    data = from_dict(DataConfig, {**ck["data"], "preload": False}, f"{run}/model.pt data")
    if model.uses_grids and ck.get("grid_spec"):
        data.grid = ck["grid_spec"]
    frames = np.arange(len(t)) if frames is None else np.unique(np.asarray(frames, np.int64))
    samples = TraversalSamples(
        [t],
        [frames],
        data,
        images=model.uses_images,
        grids=model.uses_grids,
        grid_shape=ck.get("grid_shape"),
    )
    n = len(frames)
    choice = inference_precision(model, ck, precision, device, max(1, min(batch, n)), sparse)
    logger.info(f"describe {t.name}: precision {choice.precision} ({precision}: {choice.reason})")
    fn = descriptor_fn(model, device, choice.precision, sparse, compile)
    out_list = []
    for s in range(0, n, batch):
        chunk = np.arange(s, min(s + batch, n))
        out_list.append(fn(*samples.load(padded(chunk, min(batch, n))))[: len(chunk)].numpy())
    desc = np.concatenate(out_list) if out_list else np.zeros((0, model.dim), np.float32)
    if whiten:
        desc = whitening.apply((ck.get("whitening") or {}).get(stage or "model"), desc)
    if not np.isfinite(desc).all():
        raise DataError(
            checkpoint_path(run, stage), f"the model gives non-finite descriptors on {t.path}"
        )
    ts = np.asarray(t.timestamps, dtype=np.int64)[frames]
    out = (
        Path(out)
        if out
        else Path(run) / "descriptors" / f"{t.name}{'.' + stage if stage else ''}.npz"
    )
    write_npz(out, compressed=False, timestamps=ts, descriptors=desc.astype(np.float32))
    logger.info(f"wrote {out}: {len(ts)} descriptors of {desc.shape[1]} dimensions")
    return ts, desc.astype(np.float32)


def inference_precision(model, ck, requested, device="cpu", batch=16, sparse=False):
    """learning.precision.Choice for describing with `model` (its checkpoint `ck` gives the input
    shapes): auto times descriptor_fn in fp32 and bf16 on a batch of those shapes."""
    w, h = ck["data"]["image_size"]
    grid = ck.get("grid_shape")
    return P.choose(
        requested,
        device,
        key=("describe", repr(ck["model_kwargs"]), (w, h), grid and tuple(grid), batch, sparse),
        probe=P.inference_probe(
            lambda m, p: descriptor_fn(m, device, p, sparse),
            model,
            P.random_inputs(model, (3, h, w), grid and tuple(grid), max(1, batch), device),
        ),
    )


def descriptor_fn(model, device="cpu", precision="fp32", sparse=False, compile=False):
    """fn(images | None, grids | None) -> (B, D) float32 CPU tensor: the model's fp32 or bfloat16
    inference, optionally with the sparse structure layers and torch.compile'd branches (tens of
    seconds to compile, then 2x faster for the appearance branch in bf16; every new input shape
    compiles again). For timing and describing; `model` is changed in place (layouts)."""
    device = torch.device(device)
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be fp32 or bf16, got {precision!r}")
    fast = precision == "bf16"
    if fast and model.appearance is not None:
        model.appearance.to(memory_format=torch.channels_last)  # oneDNN's preferred layouts
    if fast and model.structure is not None:
        model.structure.to(memory_format=torch.channels_last_3d)
    structure = (
        SparseStructure(model.structure)
        if sparse and model.structure is not None
        else model.structure
    )
    appearance = model.appearance
    if compile:
        appearance = appearance and torch.compile(appearance)
        structure = structure if sparse or structure is None else torch.compile(structure)
    layout = torch.channels_last if fast else torch.preserve_format

    def fn(images, grids):
        amp = (
            torch.autocast(device.type, dtype=torch.bfloat16) if fast else contextlib.nullcontext()
        )
        with torch.inference_mode(), amp:
            g_a = (
                appearance(images.to(device, memory_format=layout))
                if appearance is not None
                else None
            )
            if grids is not None and fast and not sparse:
                grids = grids.unsqueeze(1).contiguous(memory_format=torch.channels_last_3d)
            g_s = structure(grids.to(device)) if structure is not None else None
            return model.fuse(g_a, g_s).float().cpu()

    return fn


def read_descriptors(path):
    """(timestamps, descriptors) of a file that describe() wrote."""
    f = read_npz(
        path, "descriptor file", timestamps=("iu", (None,)), descriptors=("f", (None, None))
    )
    if len(f["timestamps"]) != len(f["descriptors"]):
        raise DataError(
            path, f"{len(f['timestamps'])} timestamps but {len(f['descriptors'])} descriptors"
        )
    return f["timestamps"], f["descriptors"]
