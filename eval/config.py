"""The settings of an evaluation (EvalConfig) and how they are read: a TOML file, a preset of
eval/presets/ ("cpu-small"), a dict of overrides, or an EvalConfig built in code (as_config)."""

from dataclasses import dataclass, field
from pathlib import Path

from core.config import COUNT_MAX, WORKERS_MAX, choice, from_dict, load, ranged, validate
from learning.precision import PRECISIONS
from learning.split import PARTS

from . import baselines as baseline_registry
from .sim_to_real import STUDIES


@dataclass
class EvalConfig:
    runs: list[str] = field(default_factory=list)  # run folders, or folders holding runs
    data: str = ""  # dataset folder
    models: str = ""  # real RobotCar: the SDK's models/ folder
    out: str = ""  # report folder
    part: str = choice("test", *PARTS)  # split part evaluated
    baselines: list[str] = choice(
        ["netvlad", "densevlad", "seqslam", "mpf"], *baseline_registry.names()
    )
    netvlad: dict = field(default_factory=dict)  # parameters of each baseline (its Config)
    densevlad: dict = field(default_factory=dict)
    seqslam: dict = field(default_factory=dict)
    mpf: dict = field(default_factory=dict)
    seqslam_lengths: list[int] = ranged([40, 80], 1, 10**4)  # frames at spacing_m
    spacing_m: float = ranged(0.5, 0.0, 1000.0)  # 0: every frame
    train_frames: int = ranged(
        300, 1, COUNT_MAX
    )  # training frames per traversal fitting the baselines and PCA
    dims: list[int] = ranged([64, 128, 256, 512], 1, 65536)
    recall_ns: list[int] = ranged([1, 5, 10], 1, COUNT_MAX)
    max_pairs: int = ranged(0, 0, COUNT_MAX)  # 0: all unique pairs
    figure_queries: int = ranged(6, 0, 1000)
    timing_batch: int = ranged(8, 1, 4096)
    timing_repeats: int = ranged(3, 1, 1000)
    describe_batch: int = ranged(16, 1, 4096)
    workers: int = ranged(
        1, 0, WORKERS_MAX
    )  # traversals described at once (core.parallel; 0: one per core)
    ray: str = ""  # or as tasks on this Ray cluster ("auto": a local one of `workers` CPUs)
    precision: str = choice("auto", *PRECISIONS)  # for our networks and the CNN baselines
    # an image set in the VPR-Bench layout instead of `data` (eval.images, eval.vprbench)
    images: str = ""  # DATASET with query/, ref/, ground_truth_new.npy
    fit: str = ""  # NetVLAD / DenseVLAD fitting images: "" = the set's own
    #                                    reference images; or a VPR-Bench set or traversal dataset
    fit_images: int = ranged(300, 1, COUNT_MAX)  # at most this many fitting images
    sequence: str = choice(
        "auto", "auto", "yes", "no"
    )  # are query and ref sets sequences (SeqSLAM, MPF)?
    study: str = choice("", "", *STUDIES)  # eval.sim_to_real; runs given as ROLE=RUN


PRESETS = Path(__file__).parent / "presets"


def load_config(path=None, overrides=None):
    """EvalConfig from a TOML file (a path, or a preset name such as "cpu-small" from
    eval/presets/) and overrides (a dict; None values skipped)."""
    if path is not None and not Path(path).exists() and (PRESETS / f"{path}.toml").exists():
        path = PRESETS / f"{path}.toml"
    config = load(EvalConfig, path, overrides)
    for name in baseline_registry.names():
        baseline_registry.check_params(name, getattr(config, name), f"{path or 'evaluate'}: {name}")
    return config


def as_config(config):
    """A checked EvalConfig from an EvalConfig built in code (checked as loading checks one), a
    dict of its keys, or a TOML path or preset name (load_config)."""
    if isinstance(config, EvalConfig):
        validate(config, "evaluate")
        return config
    if isinstance(config, dict):
        return from_dict(EvalConfig, config, "evaluate")
    return load_config(config)
