"""The paper's baselines behind one public face, so that users can run them on their own images:

    b = eval.baselines.get("seqslam", ds=40)
    b.fit(train_images)        # no-op where nothing is learned; a list of sequences allowed
    D = b.distances(query_images, database_images)   # (queries x database), smaller is closer

Images are sequences of HxWx3 uint8 RGB arrays in drive order (the sequence methods use it).
"""

import importlib

from core.config import from_dict
from core.errors import ConfigError

# name -> (module, class, its config class); imported lazily so that e.g. SeqSLAM does not load
# torch.
_REGISTRY = {
    "netvlad": ("netvlad", "NetVLAD", "NetVLADConfig"),
    "densevlad": ("densevlad", "DenseVLAD", "DenseVLADConfig"),
    "seqslam": ("seqslam", "SeqSLAM", "SeqSLAMConfig"),
    "mpf": ("mpf", "MultiProcessFusion", "MPFConfig"),
}


def names():
    return list(_REGISTRY)


def get(name, **params):
    """A baseline by name with its parameters (each class documents them)."""
    if name not in _REGISTRY:
        raise ConfigError(f"unknown baseline {name!r}; known: {', '.join(_REGISTRY)}")
    module, cls, _ = _REGISTRY[name]
    return getattr(importlib.import_module(f"{__name__}.{module}"), cls)(**params)


def configured(config):
    """[(name, params)] of an EvalConfig's `baselines`, each with its settings table and the
    evaluation's precision where it takes one; ConfigError naming any unknown baseline."""
    unknown = [n for n in config.baselines if n not in _REGISTRY]
    if unknown:
        raise ConfigError(
            f"unknown baseline(s) {', '.join(unknown)}; known: {', '.join(_REGISTRY)}"
        )
    out = []
    for name in config.baselines:
        params = dict(getattr(config, name, {}) or {})
        if name in ("netvlad", "mpf"):
            params.setdefault("precision", config.precision)
        out.append((name, params))
    return out


def check_params(name, params, source):
    """ConfigError naming `source` unless `params` are valid settings of baseline `name` (keys,
    types and ranges, as building it would check): a bad setting stops evaluate at load."""
    module, _, config = _REGISTRY[name]
    from_dict(getattr(importlib.import_module(f"{__name__}.{module}"), config), params, source)
