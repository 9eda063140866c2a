"""Training configuration (a dataclass tree loadable from TOML; presets in learning/presets/)."""

from dataclasses import dataclass, field
from pathlib import Path

from core.config import COUNT_MAX, SEED_MAX, WORKERS_MAX, choice, load, ranged

from .augment import AugmentConfig
from .losses import LOSSES
from .mining import MiningConfig
from .networks import FUSIONS, MODALITIES, STRUCTURE_DEPTHS
from .pairs import PairConfig
from .precision import PRECISIONS

PRESETS = Path(__file__).parent / "presets"


@dataclass
class DataConfig:
    image_size: tuple[int, int] = ranged(
        (64, 48), 8, 4096
    )  # (W, H) the CNN sees, after the hood crop
    crop_bottom: int = ranged(0, 0, 4096)  # rows of car hood cut off the full image
    grid: str = "bo"  # grid spec name, or a prefix matching one file
    traversals: list[str] = field(default_factory=list)  # names to use; empty = all
    preload: bool = True  # hold every sample in memory (small data)
    models: str = ""  # real RobotCar: the SDK's models/ folder


@dataclass
class SplitConfig:
    """Geographically disjoint parts of the route, as fractions of its arc length (measured along
    the first traversal). Samples of one part closer than gap_m to another part are dropped
    (train gives way to val and test, val to test). A dataset's split.toml, or a [split] table
    in its world.toml, overrides these."""

    train: tuple[float, float] = ranged((0.0, 0.6), 0.0, 1.0, ordered=True)
    val: tuple[float, float] = ranged((0.6, 0.8), 0.0, 1.0, ordered=True)
    test: tuple[float, float] = ranged((0.8, 1.0), 0.0, 1.0, ordered=True)
    gap_m: float = ranged(20.0, 0.0, 1e5)


@dataclass
class StageConfig:
    iterations: int = ranged(1000, 0, COUNT_MAX)  # 0: the starting weights as they are (init_run's)
    batch_size: int = ranged(12, 3, 3072)  # items (pairs or triplets) per batch, a multiple of 3
    lr: float = ranged(1e-3, 0.0, 10.0, open_lo=True)


@dataclass
class TrainConfig:
    seed: int = ranged(0, 0, SEED_MAX)
    device: str = "auto"  # auto = cuda when available
    threads: int = ranged(
        0, 0, WORKERS_MAX
    )  # torch CPU threads; 0 = all cores. 1 is far faster on a CPU
    #                              that other jobs keep busy (no spinning at OpenMP barriers)
    modality: str = choice("composite", *MODALITIES)
    fusion: str = choice("concat", *FUSIONS)
    dim_f: int = ranged(0, 0, 8192)  # 0: the fusion's natural size
    c_f: int = ranged(128, 1, 4096)
    depth_s: int = choice(9, *STRUCTURE_DEPTHS)
    staged: bool = True  # composite: train each branch alone first, then the compound
    init_run: str = ""  # fine-tune: each stage starts from this run's weights of that stage
    #                              (<run>/<stage>/best.pt), e.g. sim pre-training -> real data
    branches_from: str = ""  # a staged composite: take each branch stage from this run where it
    #                              was trained alike (same seed, inputs, split and stage settings),
    #                              train only the rest (several fusions on the same branches)
    whiten: bool = True  # PCA-whiten the final descriptors (learning.whitening), fitted
    whiten_samples: int = ranged(2000, 1, COUNT_MAX)  # on this many training samples after training
    loss: str = choice("margin", *LOSSES)
    alpha: float = ranged(0.3, 0.0, 1000.0, open_lo=True)
    m: float = ranged(1.0, 0.0, 1000.0, open_lo=True)
    precision: str = choice("auto", *PRECISIONS)  # (learning.precision: auto = bf16 only where
    #                              native and measured faster, e.g. AMX; fp32 elsewhere)
    bf16: bool | None = None  # older key: true / false, when set, wins over precision
    resolved_precision: dict = field(default_factory=dict)  # written by training: per stage
    #                              {requested, precision, reason}; a resumed run keeps it
    optimizer: str = choice("sgd", "sgd", "adam")  # sgd: momentum 0.9, as the paper
    weight_decay: float = ranged(0.0, 0.0, 1.0)
    appearance: StageConfig = field(default_factory=lambda: StageConfig(batch_size=24))
    structure: StageConfig = field(default_factory=lambda: StageConfig(batch_size=24))
    composite: StageConfig = field(default_factory=StageConfig)
    checkpoint_every: int = ranged(200, 1, COUNT_MAX)
    val_every: int = ranged(200, 1, COUNT_MAX)
    val_max_samples: int = ranged(2000, 1, 10**5)  # their distances are a square matrix
    log_every: int = ranged(20, 1, COUNT_MAX)
    data: DataConfig = field(default_factory=DataConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    pairs: PairConfig = field(default_factory=PairConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)
    # photometric and geometric augmentation of the training images (off by default)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


def requested_precision(config):
    """What the config asks for: the older `bf16` key when it is set, else `precision`."""
    if config.bf16 is not None:
        return "bf16" if config.bf16 else "fp32"
    return config.precision


def stages_of(config):
    """The stages a config trains, in order: each branch alone, then the compound network, for a
    staged composite model; otherwise its one modality."""
    if config.modality == "composite" and config.staged:
        return ["appearance", "structure", "composite"]
    return [config.modality]


def model_kwargs(config, stage):
    """learning.build_model's arguments for `stage`'s network (checkpoints record them)."""
    return {
        "modality": stage,
        "fusion": config.fusion,
        "dim_f": (config.dim_f or None) if stage == "composite" else None,
        "c_f": config.c_f,
        "depth_s": config.depth_s,
    }


def stage_precision(config, stage):
    """The precision `stage` trains in: as resolved for it, fp32 when not resolved."""
    return config.resolved_precision.get(stage, {}).get("precision", "fp32")


def preset_path(name):
    """learning/presets/<name>.toml, for a bare preset name like 'cpu-small'."""
    return PRESETS / f"{name}.toml"


def load_config(path=None, overrides=None):
    """TrainConfig from a TOML file (a path or a preset name) and overrides."""
    if path is not None and not Path(path).exists() and preset_path(path).exists():
        path = preset_path(path)
    return load(TrainConfig, path, overrides)
