"""The studies of our descriptor in a traversal evaluation: the grid kind and depth of the
structure-only descriptor (Table II, grid_study) and the descriptor's dimension (Fig. 4,
dim_study). The sim-to-real study is eval.sim_to_real's."""

import numpy as np

from learning.pca import PCA

from .metrics import ground_truth, pairwise_distances
from .scoring import average, pair_metrics


def grid_study(results):
    """Table II: structure-only descriptors by depth d_S and grid kind (mAP, Recall@1)."""
    table = {}
    for name, r in results.items():
        m = r["meta"]
        if r["kind"] == "ours" and m.get("modality") == "structure" and r["mean"]["pairs"]:
            key = f"{m['depth_s']}"
            table.setdefault(key, {}).setdefault(
                m["grid"],
                {"ap": r["mean"]["ap"], "recall@1": r["mean"]["recall"]["1"], "source": name},
            )
    return table


class _Pairs:
    """The evaluation's traversal pairs and test frames, scoring any descriptor on them."""

    def __init__(self, pairs, by_name, frames_of):
        self.pairs, self.by_name, self.frames_of = pairs, by_name, frames_of

    def score(self, desc_of, metric):
        """{ap, recall@1, pairs} of the descriptors desc_of(traversal name, frames)."""
        rows = []
        for q, db in self.pairs:
            fq, fdb = self.frames_of[q], self.frames_of[db]
            gt = ground_truth(self.by_name[q].poses[fq], self.by_name[db].poses[fdb])
            d = pairwise_distances(desc_of(q, fq), desc_of(db, fdb), metric)
            rows.append(pair_metrics(d, gt, [1]))
        m = average(rows)
        return {"ap": m.get("ap"), "recall@1": m.get("recall", {}).get("1"), "pairs": m["pairs"]}


def dim_study(config, sources, traversals, train, pairs, by_name, frames_of):
    """Fig. 4: mAP and Recall@1 against dim_f for our linear projections (runs with dim_f), our
    concatenated descriptor reduced by PCA, and NetVLAD reduced by PCA. PCA is fitted on the
    training frames; a dimension the training set cannot support is reported as such."""
    study = {"ours linear": {}, "ours PCA": {}, "NetVLAD PCA": {}}
    scored = _Pairs(pairs, by_name, frames_of)
    for s in sources:
        if (
            s.kind == "ours"
            and s.meta.get("modality") == "composite"
            and s.meta.get("fusion") == "linear"
            and s.meta.get("dim_f")
        ):
            study["ours linear"][str(s.meta["dim_f"])] = scored.score(
                lambda n, f, s=s: s.descriptors[n][f], "l1"
            )
    concat = next(
        (
            s
            for s in sources
            if s.kind == "ours" and s.meta.get("fusion") == "concat" and s.meta.get("stage") is None
        ),
        None,
    )
    if concat is not None:
        tr = np.concatenate(
            [concat.descriptors[t.name][f] for t, f in zip(traversals, train) if len(f)]
        )
        for dim in config.dims:
            study["ours PCA"][str(dim)] = _pca_point(
                dim, tr, lambda n, f: concat.descriptors[n][f], "l1", scored
            )
    netvlad = next((s for s in sources if s.name == "NetVLAD"), None)
    if netvlad is not None:
        raw = netvlad.meta["raw"]  # of the test frames, which are all that `scored` asks for
        for dim in config.dims:
            study["NetVLAD PCA"][str(dim)] = _pca_point(
                dim, netvlad.meta["train_raw"], lambda n, f: raw[n], "l2", scored
            )
    return study


def _pca_point(dim, train_desc, desc_of, metric, scored):
    if dim >= train_desc.shape[1]:
        return {"skipped": f"descriptor has only {train_desc.shape[1]} dimensions"}
    if dim + 1 > len(train_desc):
        return {"skipped": f"PCA to {dim} needs more than {len(train_desc)} training descriptors"}
    pca = PCA(dim, whiten=True).fit(train_desc)
    return scored.score(lambda n, f: pca.transform(desc_of(n, f)), metric)
