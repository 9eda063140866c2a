"""Training configuration (a dataclass tree loadable from TOML; presets in learning/presets/)."""
from dataclasses import dataclass, field
from pathlib import Path

from structvpr.config import load

from .mining import MiningConfig
from .pairs import PairConfig

PRESETS = Path(__file__).parent / "presets"


@dataclass
class DataConfig:
    image_size: tuple[int, int] = (64, 48)       # (W, H) the CNN sees, after the hood crop
    crop_bottom: int = 0                          # rows of car hood cut off the full image
    grid: str = "bo"                              # grid spec name, or a prefix matching one file
    traversals: list[str] = field(default_factory=list)  # names to use; empty = all
    preload: bool = True                          # hold every sample in memory (small data)
    models: str = ""                              # real RobotCar: the SDK's models/ folder


@dataclass
class SplitConfig:
    """Geographically disjoint parts of the route, as fractions of its arc length (measured along
    the first traversal). Samples of one part closer than gap_m to another part are dropped
    (train gives way to val and test, val to test). A dataset's split.toml, or a [split] table
    in its world.toml, overrides these."""
    train: tuple[float, float] = (0.0, 0.6)
    val: tuple[float, float] = (0.6, 0.8)
    test: tuple[float, float] = (0.8, 1.0)
    gap_m: float = 20.0


@dataclass
class StageConfig:
    iterations: int = 1000
    batch_size: int = 12         # items (pairs or triplets) per batch, a multiple of 3
    lr: float = 1e-3


@dataclass
class TrainConfig:
    seed: int = 0
    device: str = "auto"         # auto = cuda when available
    threads: int = 0             # torch CPU threads; 0 = all cores. 1 is far faster on a CPU
    #                              that other jobs keep busy (no spinning at OpenMP barriers)
    modality: str = "composite"  # composite | appearance | structure
    fusion: str = "concat"       # concat | weighted | linear | mlp
    dim_f: int = 0               # 0: the fusion's natural size
    c_f: int = 128
    depth_s: int = 9
    staged: bool = True          # composite: train each branch alone first, then the compound
    init_run: str = ""           # fine-tune: each stage starts from this run's weights of that stage
    #                              (<run>/<stage>/best.pt), e.g. sim pre-training -> real data
    branches_from: str = ""      # a staged composite: take each branch stage from this run where it
    #                              was trained alike (same seed, inputs, split and stage settings),
    #                              train only the rest (several fusions on the same branches)
    whiten: bool = True          # PCA-whiten the final descriptors (learning.whitening), fitted
    whiten_samples: int = 2000   # on this many training samples after training
    loss: str = "margin"         # margin | contrastive | triplet
    alpha: float = 0.3
    m: float = 1.0
    precision: str = "auto"      # auto | fp32 | bf16 (learning.precision: auto = bf16 only where
    #                              native and measured faster, e.g. AMX; fp32 elsewhere)
    bf16: bool | None = None     # older key: true / false, when set, wins over precision
    resolved_precision: dict = field(default_factory=dict)  # written by training: per stage
    #                              {requested, precision, reason}; a resumed run keeps it
    optimizer: str = "sgd"       # sgd (momentum 0.9, as the paper) | adam
    weight_decay: float = 0.0
    appearance: StageConfig = field(default_factory=lambda: StageConfig(batch_size=24))
    structure: StageConfig = field(default_factory=lambda: StageConfig(batch_size=24))
    composite: StageConfig = field(default_factory=StageConfig)
    checkpoint_every: int = 200
    val_every: int = 200
    val_max_samples: int = 2000
    log_every: int = 20
    data: DataConfig = field(default_factory=DataConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    pairs: PairConfig = field(default_factory=PairConfig)
    mining: MiningConfig = field(default_factory=MiningConfig)


def requested_precision(config):
    """What the config asks for: the older `bf16` key when it is set, else `precision`."""
    if config.bf16 is not None:
        return "bf16" if config.bf16 else "fp32"
    return config.precision


def preset_path(name):
    """learning/presets/<name>.toml, for a bare preset name like 'cpu-small'."""
    return PRESETS / f"{name}.toml"


def load_config(path=None, overrides=None):
    """TrainConfig from a TOML file (a path or a preset name) and overrides."""
    if path is not None and not Path(path).exists() and preset_path(path).exists():
        path = preset_path(path)
    return load(TrainConfig, path, overrides)
