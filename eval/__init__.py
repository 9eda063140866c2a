"""eval: the paper's evaluation protocol, metrics, baselines and report.

The traversal protocol is eval.evaluate (its steps in eval.runs, eval.sources,
eval.baseline_sources, eval.scoring, eval.descriptor_studies, eval.timing, eval.report); an image
set's evaluation is eval.images (eval.image_sequences, eval.image_methods, eval.report_images).

eval.evaluate_main(config) -> metrics dict; writes REPORT/report.md, metrics.json, figures/,
    log.txt
    config: eval.EvalConfig, a TOML path, or a dict (keys as EvalConfig: runs, data, out, ...)
eval.load_config(path_or_preset=None, overrides=None) -> EvalConfig; presets in eval/presets/
    ("cpu-small": every baseline, small enough for 2 CPU cores on a tiny dataset); the
    defaults are the paper's settings.
    config.images instead of config.data: an image set in the VPR-Bench layout (eval.images)
eval.vprbench.open_image_set(path) -> ImageSet (query/, ref/, ground_truth_new.npy);
    write_image_set(root, queries, refs, ground_truth)
eval.export_set.main(ExportSetConfig(data=..., format=..., query=..., database=..., out=...)): a
    query x database pair as VPR-Bench, VPR-methods-evaluation, hloc or PointNetVLAD test set
eval.sim_to_real: the sim-to-real study (runs by role, ROLE=RUN; random-init rows; spread over
    seeds)
eval.metrics: recall_at_n, average_precision, pr_curve, ground_truth, pairwise_distances, nearest,
    best_match_pr / best_match_ap (VPR-Bench's PR and AUC of each query's best match)
eval.baselines.get(name, **params): netvlad | densevlad | seqslam | mpf, each with
    fit(train_images, poses=None) and distances(query_images, database_images)
"""

import importlib

_WHERE = {"evaluate_main": "evaluate", "EvalConfig": "config", "load_config": "config"}
__all__ = list(_WHERE)


def __getattr__(name):  # lazy: `structvpr --help` must not load torch or faiss
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
