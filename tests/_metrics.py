"""Checks of an evaluation's metrics.json shared by the end-to-end tests."""

import pytest


def assert_every_pair_scored(metrics, methods):
    """`methods` (and no other) are in metrics.json, each with finite numbers in range on every
    traversal pair, and its averages those of its pairs."""
    pairs = [tuple(p) for p in metrics["pairs"]]
    ns = [str(n) for n in metrics["config"]["recall_ns"]]
    assert pairs and list(metrics["methods"]) == methods
    for name, r in metrics["methods"].items():
        assert [(p["query"], p["database"]) for p in r["pairs"]] == pairs, name
        for p in r["pairs"]:
            assert p["status"] == "ok", (name, p)
            # sequence methods see the spaced frames: no more than the others
            assert 0 < p["queries_with_match"] <= p["queries"] <= metrics["frames"][p["query"]], (
                name,
                p,
            )
            assert 0 < p["database_frames"] <= metrics["frames"][p["database"]], (name, p)
            # comparisons are False for NaN: a non-finite number fails these too
            assert 0 < p["ap"] <= 1, (name, p)
            recalls = [p["recall"][n] for n in ns]
            assert all(0 <= x <= 1 for x in recalls) and recalls == sorted(recalls), (
                name,
                p,
            )  # grows with N
        mean = r["mean"]
        assert (mean["pairs"], mean["pairs_without_matches"]) == (len(pairs), 0), name
        assert mean["ap"] == pytest.approx(sum(p["ap"] for p in r["pairs"]) / len(pairs)), name
        for n in ns:
            assert mean["recall"][n] == pytest.approx(
                sum(p["recall"][n] for p in r["pairs"]) / len(pairs)
            ), name
