"""Evaluation on image sets in the VPR-Bench layout (eval.vprbench, eval.images, eval.study): a
small set written from the rendered tiny dataset (queries autumn-sun, references summer-sun,
ground truth from the poses), bad inputs, the metrics against a hand computation, tiny trained
runs, the baselines and the sim-to-real study."""
import json

import cv2
import numpy as np
import pytest
import torch

from eval.images import evaluate_images, is_sequence, set_metrics
from eval.metrics import best_match_ap, best_match_pr, recall_at_n
from eval.study import parse_runs, random_init_model, summarise
from eval.vprbench import open_image_set, write_image_set
from learning import load_model, train_main
from learning.config import DataConfig, SplitConfig, StageConfig, TrainConfig
from learning.mining import MiningConfig
from simworld.frames import position_distances
from simworld.traversal import open_dataset
from structvpr.cli import main as cli
from structvpr.errors import ConfigError, DataError

QUIET = dict(log=lambda *a: None)
BASELINES = {"netvlad": dict(image_size=(60, 80), num_clusters=16, pca_dim=16, iterations=0),
             "densevlad": dict(vocabulary=32, pca_dim=16, step=6),
             "seqslam": dict(ds=10),
             "mpf": dict(cnn_size=(60, 80), hog_size=(120, 160), hog_cell=16, r_window=3)}


@pytest.fixture(scope="module")
def image_set(tiny_dataset, tmp_path_factory):
    """40 autumn-sun queries (every 5th one grey, jpg) against the first 30 summer-sun frames
    (png), 160x120; true matches < 3 m apart, so the last queries have none (rows [-1] / [])."""
    autumn, _, summer = open_dataset(tiny_dataset)
    half = lambda im: cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA)   # noqa: E731
    queries = [half(autumn.image(i)) for i in range(len(autumn))]
    queries = [cv2.cvtColor(q, cv2.COLOR_RGB2GRAY) if i % 5 == 0 else q for i, q in enumerate(queries)]
    refs = [half(summer.image(i)) for i in range(30)]
    near = position_distances(autumn.poses, summer.poses[:30]) < 3.0
    gt = [list(np.flatnonzero(row)) for row in near]
    root = tmp_path_factory.mktemp("vprbench") / "tinyset"
    (root / "query").mkdir(parents=True)
    for i, q in enumerate(queries):
        cv2.imwrite(str(root / "query" / f"image{i:05d}.jpg"), q if q.ndim == 2 else q[..., ::-1])
    write_image_set(root, [], refs, gt)
    raw = np.load(root / "ground_truth_new.npy", allow_pickle=True)
    last = [k for k, row in enumerate(raw) if not row[1]]
    raw[last[0], 1] = [-1]                                    # VPR-Bench's other "no match"
    np.save(root / "ground_truth_new.npy", raw, allow_pickle=True)
    return root


def _train(data, run, seed, traversals, iterations=6):
    cfg = TrainConfig(modality="appearance", staged=False, seed=seed, optimizer="adam", log_every=100,
                      val_every=100, checkpoint_every=100, mining=MiningConfig(enabled=False),
                      appearance=StageConfig(iterations, 12, 2e-3),
                      data=DataConfig(image_size=(32, 24), traversals=traversals),
                      split=SplitConfig(train=(0.0, 0.7), val=(0.7, 0.85), test=(0.85, 1.0), gap_m=1.0))
    train_main(cfg, data, run, **QUIET)
    return run


@pytest.fixture(scope="module")
def runs(tiny_dataset, tmp_path_factory):
    """Two seeds trained on autumn + summer, one on autumn + night (another condition mix)."""
    root = tmp_path_factory.mktemp("runs")
    names = [t.name for t in open_dataset(tiny_dataset)]          # autumn, night, summer
    sim = [_train(tiny_dataset, root / f"sim-s{s}", s, [names[0], names[2]]) for s in (0, 1)]
    other = _train(tiny_dataset, root / "other-mix", 0, [names[0], names[1]])
    return sim, other


def test_reader(image_set):
    s = open_image_set(image_set)
    assert len(s.query_paths) == 40 and len(s.ref_paths) == 30
    assert [p.suffix for p in s.query_paths[:2]] == [".jpg", ".jpg"] and s.ref_paths[0].suffix == ".png"
    grey = s.query_image(0)
    assert grey.shape == (120, 160, 3) and grey.dtype == np.uint8
    assert (grey[..., 0] == grey[..., 1]).all() and (grey[..., 1] == grey[..., 2]).all()
    assert s.positives.shape == (40, 30) and s.has_match[:20].all() and not s.has_match[-5:].any()
    assert s.rows == 40 and is_sequence(s.positives)
    assert not is_sequence(s.positives[np.random.default_rng(0).permutation(40)])


def test_bad_inputs(image_set, tmp_path):
    import shutil
    with pytest.raises(DataError, match="query.*missing folder"):
        (tmp_path / "a" / "ref").mkdir(parents=True)
        open_image_set(tmp_path / "a")
    with pytest.raises(DataError, match="image set folder not found"):
        open_image_set(tmp_path / "nothing")
    bad = tmp_path / "bad"
    shutil.copytree(image_set, bad)
    raw = np.load(bad / "ground_truth_new.npy", allow_pickle=True)
    raw[3, 1] = [2, 30]
    np.save(bad / "ground_truth_new.npy", raw, allow_pickle=True)
    with pytest.raises(DataError, match=r"ground_truth_new.npy: row 3 \(query 3\) names reference 30, "
                                        r"but ref/ has 30 images"):
        open_image_set(bad)
    raw[3, 1], raw[4, 0] = [2], 40
    np.save(bad / "ground_truth_new.npy", raw, allow_pickle=True)
    with pytest.raises(DataError, match="row 4 names query 40, but query/ has 40 images"):
        open_image_set(bad)
    (bad / "ground_truth_new.npy").unlink()
    with pytest.raises(DataError, match="missing ground truth"):
        open_image_set(bad)
    shutil.copy(image_set / "ground_truth_new.npy", bad)
    (bad / "ref" / "image00007.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="image00007.png: unreadable image"):
        open_image_set(bad).ref_image(7)
    # on the command line: exit 2, the file named
    out = tmp_path / "rep"
    assert cli(["evaluate", "--images", str(bad), "--out", str(out), "--baselines", "seqslam"]) == 2
    assert not (out / "metrics.json").exists()
    assert cli(["evaluate", "--images", str(tmp_path / "a"), "--out", str(out), "--baselines", "none"]) == 2


def test_metrics_hand_computed():
    # 4 queries x 5 references; query 3 has no true match
    d = np.array([[0.1, 0.5, 0.9, 0.7, 0.8],     # best 0: true
                  [0.6, 0.2, 0.3, 0.9, 0.9],     # best 1: false (true: 2, second)
                  [0.9, 0.8, 0.7, 0.4, 0.3],     # best 4: true
                  [0.5, 0.6, 0.7, 0.8, 0.35]])   # best 4: no true match, false
    pos = np.zeros((4, 5), bool)
    pos[0, 0] = pos[1, 2] = pos[2, 4] = pos[2, 3] = True
    m = set_metrics(d, pos)
    # Recall@1: queries 0 and 2 of the three with a match; Recall@5: all three
    assert m["recall@1"] == pytest.approx(2 / 3) and m["recall@5"] == 1.0
    assert recall_at_n(d, pos, [2]) == {2: 1.0}
    # Best matches by distance: 0.1 true, 0.2 false, 0.3 true, 0.35 false; two are true.
    # Thresholds loosest first -> (P, R): 0.35 (2/4, 1), 0.3 (2/3, 1), 0.2 (1/2, 1/2), 0.1 (1, 1/2), then (1, 0)
    p, r, t = best_match_pr(d, pos)
    np.testing.assert_allclose(p, [0.5, 2 / 3, 0.5, 1, 1])
    np.testing.assert_allclose(r, [1, 1, 0.5, 0.5, 0])
    np.testing.assert_allclose(t, [0.35, 0.3, 0.2, 0.1])
    # trapezoid over recall: 0.5 * (1 + 1) / 2 + 0.5 * (0.5 + 2/3) / 2 (+ 0 where recall stays)
    hand = 0.5 + 0.5 * (0.5 + 2 / 3) / 2
    assert m["ap"] == pytest.approx(hand) == pytest.approx(best_match_ap(d, pos))
    from sklearn.metrics import auc, precision_recall_curve      # VPR-Bench's own calls
    best = d.argmin(1)
    sp, sr, _ = precision_recall_curve(pos[np.arange(4), best], -d[np.arange(4), best])
    assert auc(sr, sp) == pytest.approx(hand)
    # nothing right at top 1: AP 0; a query never matched (+inf row) is no sample at all
    wrong = np.zeros((4, 5), bool)
    wrong[0, 1] = wrong[1, 0] = wrong[2, 0] = True
    assert set_metrics(d, wrong)["ap"] == 0.0
    d2 = np.vstack([d, np.full(5, np.inf)])
    assert best_match_ap(d2, np.vstack([pos, np.ones(5, bool)])) == pytest.approx(hand)


def test_random_init_is_where_training_starts(tiny_dataset, tmp_path):
    names = [t.name for t in open_dataset(tiny_dataset)]
    run = _train(tiny_dataset, tmp_path / "run0", 7, [names[0], names[2]], iterations=0)
    model, ck = load_model(run)
    init = random_init_model(ck["model_kwargs"], 7)
    state = torch.get_rng_state()
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), init.state_dict().values()))
    random_init_model(ck["model_kwargs"], 7)
    assert torch.equal(state, torch.get_rng_state())                   # global RNG untouched


def test_study_summary():
    rows = [{"role": "sim", "name": "a", "seed": 0, "recall@1": 0.80, "ap": 0.5},
            {"role": "sim", "name": "b", "seed": 1, "recall@1": 0.70, "ap": 0.6},
            {"role": "random-init", "name": "c", "seed": 0, "recall@1": 0.30, "ap": 0.2},
            {"role": "random-init", "name": "d", "seed": 1, "recall@1": 0.32, "ap": 0.2},
            {"role": "other-mix", "name": "e", "seed": 0, "recall@1": 0.72, "ap": 0.55},
            {"role": "NetVLAD", "name": "NetVLAD", "recall@1": 0.6, "ap": 0.4, "deterministic": True}]
    s = summarise(rows)
    assert list(s["roles"]) == ["sim", "random-init", "other-mix", "NetVLAD"]
    assert s["roles"]["sim"]["recall@1"]["mean"] == pytest.approx(0.75)
    assert s["roles"]["sim"]["recall@1"]["spread"] == pytest.approx(0.10)
    vs = {c["role"]: c for c in s["against_sim"]}
    assert vs["random-init"]["recall@1"]["exceeds"] is True                 # -0.44 vs spread 0.10
    assert vs["other-mix"]["recall@1"]["exceeds"] is False                  # -0.03
    assert vs["NetVLAD"]["recall@1"]["difference"] == pytest.approx(-0.15)
    assert vs["NetVLAD"]["recall@1"]["exceeds"] is True
    assert vs["other-mix"]["ap"]["exceeds"] is False                        # 0.0 vs spread 0.1
    assert parse_runs(["sim=x/y", "plain"]) == [("sim", "x/y"), (None, "plain")]
    with pytest.raises(ConfigError):
        parse_runs(["random-init=x"])


def test_evaluate_images_runs_baselines_and_study(image_set, runs, tmp_path):
    sim, other = runs
    out = tmp_path / "report"
    config = {"images": str(image_set), "out": str(out), "study": "sim-to-real",
              "runs": [f"sim={sim[0]}", f"sim={sim[1]}", f"other-mix={other}"],
              "baselines": ["netvlad", "densevlad", "seqslam", "mpf"], **BASELINES,
              "precision": "fp32", "figure_queries": 3}
    config["densevlad"] = {**BASELINES["densevlad"]}
    m = evaluate_images(config, **QUIET)
    names = list(m["methods"])
    assert names[:5] == ["sim [sim-s0]", "random-init [sim-s0]", "sim [sim-s1]", "random-init [sim-s1]",
                         "other-mix"], names
    assert names[5:] == ["NetVLAD", "DenseVLAD", "SeqSLAM (ds 10)", "Multi-Process Fusion"]
    saved = json.loads((out / "metrics.json").read_text())
    for name, r in saved["methods"].items():
        assert r["status"] == "ok", (name, r["status"])
        assert {"recall@1", "recall@5", "recall@10", "ap"} <= set(r) and r["encode_ms"] > 0
        assert 0 <= r["recall@1"] <= r["recall@5"] <= r["recall@10"] <= 1 and 0 <= r["ap"] <= 1
    # 35 queries with a match among 30 references: every image baseline far above chance (~1/6)
    for name in ("NetVLAD", "DenseVLAD", "Multi-Process Fusion"):
        assert m["methods"][name]["recall@5"] > 0.5, name
    assert m["methods"]["NetVLAD"]["meta"]["fitted_on"].startswith("30 of the set's own reference images")
    assert m["queries_with_match"] == saved["queries_with_match"] < 40 and m["sequence"]["used"]
    st = m["study"]
    assert list(st["roles"])[:3] == ["sim", "random-init", "other-mix"]
    assert st["roles"]["sim"]["n"] == 2 and st["roles"]["sim"]["seeds"] == [0, 1]
    assert {c["role"] for c in st["against_sim"]} >= {"random-init", "other-mix", "NetVLAD"}
    assert all(c["recall@1"]["exceeds"] in (True, False) for c in st["against_sim"])
    text = (out / "report.md").read_text()
    assert "Sim-to-real study" in text and "exceeds spread" in text and "nan" not in text.lower()
    assert "fitted on 30 of the set's own reference images" in text
    assert (out / "figures" / "pr" / "query__ref.png").is_file() and (out / "figures" / "retrieval.png").is_file()
    # the same seeds, the same numbers (our rows, without timings)
    again = evaluate_images({**config, "out": str(tmp_path / "again"), "baselines": []}, **QUIET)
    for name in names[:5]:
        assert {k: v for k, v in again["methods"][name].items() if k.startswith(("recall", "ap"))} == \
            {k: v for k, v in m["methods"][name].items() if k.startswith(("recall", "ap"))}


def test_cli_baselines_only_and_a_baseline_that_cannot_run(image_set, tmp_path, capsys):
    cfg = tmp_path / "eval.toml"
    cfg.write_text("[densevlad]\nvocabulary = 16\npca_dim = 8\nbin_sizes = [40]\n"   # too big for 160x120 halved
                   "[seqslam]\nds = 6\n")
    out = tmp_path / "rep"
    assert cli(["evaluate", "--images", str(image_set), "--out", str(out), "--config", str(cfg),
                "--baselines", "densevlad,seqslam", "--sequence", "no"]) == 0
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert m["DenseVLAD"]["status"].startswith("cannot run on these images: densevlad: image")
    assert m["SeqSLAM (ds 6)"]["status"].startswith("not run: the query and reference sets are not sequences")
    assert "cannot run on these images" in (out / "report.md").read_text()
    assert cli(["evaluate", "--images", str(image_set), "--out", str(out), "--config", str(cfg),
                "--baselines", "seqslam"]) == 0
    m = json.loads((out / "metrics.json").read_text())["methods"]
    assert m["SeqSLAM (ds 6)"]["status"] == "ok" and m["SeqSLAM (ds 6)"]["recall@10"] > 0.3
    # a study without a sim run, and --data with --images, are refused
    assert cli(["evaluate", "--images", str(image_set), "--out", str(out), "--study", "sim-to-real",
                "--baselines", "none"]) == 2
    assert "sim=RUN" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["evaluate", "--images", str(image_set), "--data", "x", "--out", str(out)])


def test_study_on_traversals(tiny_dataset, runs, tmp_path):
    """The same study through the traversal protocol (the path real RobotCar traversals take
    with --models): random-init run folders beside the report, roles in the averages table."""
    from eval.protocol import evaluate_main
    sim, other = runs
    out = tmp_path / "rep"
    m = evaluate_main({"data": str(tiny_dataset), "out": str(out), "study": "sim-to-real",
                       "runs": [f"sim={sim[0]}", f"sim={sim[1]}", f"other-mix={other}"], "baselines": [],
                       "precision": "fp32", "timing_repeats": 1, "dims": [8]}, **QUIET)
    assert set(m["methods"]) == {"sim [sim-s0]", "sim [sim-s1]", "random-init [sim-s0]",
                                 "random-init [sim-s1]", "other-mix"}
    assert (out / "random-init" / "sim-s0" / "model.pt").is_file()
    st = m["study"]
    assert st["roles"]["sim"]["n"] == st["roles"]["random-init"]["n"] == 2
    assert st["roles"]["random-init"]["seeds"] == [0, 1]
    assert [c["role"] for c in st["against_sim"]] == ["random-init", "other-mix"]
    assert "Sim-to-real study" in (out / "report.md").read_text()
    with pytest.raises(ConfigError, match="give every run a role"):
        evaluate_main({"data": str(tiny_dataset), "out": str(out), "study": "sim-to-real",
                       "runs": [f"sim={sim[0]}", str(other)], "baselines": []}, **QUIET)


def test_name_order_and_grey_png(tmp_path):
    """Numbers in file names compare as numbers; a grey png is read as three equal channels."""
    root = tmp_path / "set"
    for sub in ("query", "ref"):
        (root / sub).mkdir(parents=True)
        for i in (10, 2, 1):
            cv2.imwrite(str(root / sub / f"{i}.png"), np.full((8, 8), 10 * i, np.uint8))
    np.save(root / "ground_truth_new.npy", np.array([[0, [0]], [1, []], [2, [2, 1]]], dtype=object),
            allow_pickle=True)
    s = open_image_set(root)
    assert [p.name for p in s.query_paths] == ["1.png", "2.png", "10.png"]
    assert s.query_image(2).shape == (8, 8, 3) and (s.query_image(2) == 100).all()
    assert s.positives.tolist() == [[True, False, False], [False, False, False], [False, True, True]]


def test_fit_on_another_set_or_on_traversals(image_set, tiny_dataset, tmp_path):
    base = {"images": str(image_set), "baselines": ["densevlad", "netvlad"], **BASELINES,
            "precision": "fp32", "figure_queries": 0, "fit_images": 21}
    base["netvlad"] = {**BASELINES["netvlad"], "iterations": 1, "batch_size": 2, "num_negatives": 2}
    m = evaluate_images({**base, "out": str(tmp_path / "a"), "fit": str(image_set)}, **QUIET)
    assert m["methods"]["DenseVLAD"]["meta"]["fitted_on"] == f"21 reference images of {image_set}"
    m = evaluate_images({**base, "out": str(tmp_path / "b"), "fit": str(tiny_dataset)}, **QUIET)
    assert m["methods"]["NetVLAD"]["meta"]["fitted_on"].startswith("21 frames of 3 traversal(s)")
    assert m["methods"]["NetVLAD"]["status"] == "ok" and m["methods"]["DenseVLAD"]["recall@5"] > 0.5
    assert "fitted on 21 frames of 3 traversal(s)" in (tmp_path / "b" / "report.md").read_text()


def test_appearance_branch_of_composite_and_structure_runs():
    from eval.images import appearance_model
    from learning import build_model
    kwargs = dict(modality="composite", fusion="linear", dim_f=32, c_f=16, depth_s=6)
    model = random_init_model(kwargs, 3)
    app, ck = appearance_model(model, {"model_kwargs": kwargs, "data": {"image_size": [32, 24]}})
    x = torch.rand(2, 3, 24, 32) - 0.5
    with torch.no_grad():
        assert torch.equal(app(x, None), model.appearance(x)) and app.dim == 16
    assert ck["model_kwargs"]["modality"] == "appearance" and ck["grid_shape"] is None
    # the composite network's appearance branch starts where an appearance-only one does
    alone = random_init_model(dict(modality="appearance", c_f=16), 3)
    assert all(torch.equal(a, b) for a, b in zip(alone.appearance.state_dict().values(),
                                                 model.appearance.state_dict().values()))
    assert appearance_model(build_model("structure", c_f=16, depth_s=6), {})[0] is None
