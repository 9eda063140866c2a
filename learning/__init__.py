"""learning: the compound descriptor of Oertel et al. (RA-L 2020), its training and its use.

    model = learning.build_model(modality="composite"|"appearance"|"structure",
                                 fusion="concat"|"weighted"|"linear"|"mlp", dim_f=None, c_f=128,
                                 depth_s=9)
        forward(images (B,3,H,W) float32 | None, grids (B,X,Y,Z) float32 | None) -> (B, model.dim);
        model.appearance, model.structure: the branches (None when the modality lacks one).
    learning.train_main(config, data_dir, run_dir, resume=False) -> RUN/model.pt
        config: a TrainConfig, a TOML path or a preset name ("cpu-small", "paper").
    learning.train_samples(config, train, val, run_dir, resume=False): the same on sample sets
        (learning.data.MemorySamples / TraversalSamples).
    learning.describe(run, traversal, stage=None, out=None, batch=16, device=None,
                      precision="auto"|"fp32"|"bf16", sparse=False, compile=False)
        -> (timestamps int64 (N,), descriptors float32 (N, D))
        every frame of the traversal, in order; also written atomically to
        RUN/descriptors/<traversal name>[.<stage>].npz (arrays "timestamps", "descriptors").
        stage="appearance" / "structure" gives the branch a staged run trained alone.
    learning.read_descriptors(path) -> (timestamps, descriptors)
    learning.descriptor_fn(model, device="cpu", precision="fp32"|"bf16", sparse=False,
                           compile=False)
        -> fn(images, grids) -> (B, D): the inference describe() uses (optionally bfloat16 +
        channels-last, the sparse structure layers, torch.compile); for timing tables.
    learning.load_model(run, stage=None) -> (model in eval mode, checkpoint dict)
    trust_run=True (train_main, train_samples, describe, load_model): also read run files that
        hold pickled objects (older runs; reading runs their code): learning.checkpoint.

A run folder holds config.toml, split.json (per traversal: timestamps and their part,
train | val | test | gap; evaluation should use the "test" frames), <stage>/{last,best}.pt,
<stage>/curves.png, tb/ and model.pt.
Inputs: images are hood-cropped (data.crop_bottom rows) and resized to data.image_size, scaled
to [-0.5, 0.5]; grids are recon.load_grids(...).dense(...) as they are.
"""

import importlib

# Lazy, so that `import learning` (for its config or one module) does not load torch.
_WHERE = {
    "build_model": "networks",
    "train_main": "train",
    "train_samples": "train",
    "TrainingDiverged": "loop",
    "describe": "descriptors",
    "load_model": "descriptors",
    "read_descriptors": "descriptors",
    "descriptor_fn": "descriptors",
    "TrainConfig": "config",
    "load_config": "config",
}
__all__ = list(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
