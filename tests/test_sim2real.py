"""`structvpr benchmark sim2real --real FOLDER --out DIR` (structvpr.benchmark.sim2real*): the
shipped recipes, bad recipes, and a small study end to end on two image sets written from the
rendered tiny dataset (its autumn-sun and night frames as queries against its summer-sun
frames), run again (nothing to do, the same report), its report rebuilt, an evaluation lost and
redone, and bad input refused before anything runs."""

import json
import math
import re

import cv2
import numpy as np
import pytest

from core.errors import ConfigError
from core.frames import position_distances
from eval.vprbench import write_image_set
from simworld.traversal import open_dataset
from structvpr import benchmark
from structvpr.benchmark import sim2real
from structvpr.cli import main as cli

# Two variants (the second at another learning rate) x two seeds on two 16 m drives of the
# tiny world; four training iterations on 32x24 images; the baselines at their smallest.
SMALL = """kind = "sim2real"
name = "small"
seeds = [0, 1]
workers = 2

[train]
precision = "fp32"
checkpoint_every = 2
val_every = 2
log_every = 2
whiten_samples = 50
appearance = {iterations = 4, batch_size = 6, lr = 0.001}
pairs = {positive_m = 3.0, negative_m = 6.0}
data = {image_size = [32, 24]}

[data]
world = "tiny"
spacing = 1.0
distance = 16.0
resolution = [96, 72]
conditions = ["summer-sun", "night"]

[split]
train = [0.0, 0.7]
val = [0.7, 1.0]
test = [1.0, 1.0]
gap_m = 1.0

[[variants]]
name = "sim"

[[variants]]
name = "sim-lr"
train = {appearance = {lr = 0.003}}

[eval]
figure_queries = 2
precision = "fp32"
netvlad = {image_size = [48, 64], num_clusters = 4, pca_dim = 8, iterations = 0}
densevlad = {vocabulary = 8, pca_dim = 8, step = 8}
mpf = {cnn_size = [48, 64], hog_size = [64, 96], hog_cell = 16, r_window = 3}
seqslam = {ds = 5}
"""
SETS = ("autumn", "night")  # autumn: a sequence (SeqSLAM and MPF run), night: not
ROWS = ("sim", "sim-lr", "random-init", "NetVLAD", "DenseVLAD", "SeqSLAM (ds 5)")
ROWS += ("Multi-Process Fusion",)


@pytest.fixture(scope="module")
def real(tiny_dataset, tmp_path_factory):
    """FOLDER: autumn/ and night/ (every second frame of that traversal at 80x60 against every
    second summer-sun frame; true matches < 3 m apart), and a folder that is not a set."""
    autumn, night, summer = open_dataset(tiny_dataset)
    small = lambda t: [  # noqa: E731
        cv2.resize(t.image(i), (80, 60), interpolation=cv2.INTER_AREA) for i in range(0, 40, 2)
    ]
    root = tmp_path_factory.mktemp("real")
    for name, t, sequence in (("autumn", autumn, True), ("night", night, False)):
        near = position_distances(t.poses[::2], summer.poses[::2]) < 3.0
        gt = [list(np.flatnonzero(row)) for row in near]
        write_image_set(root / name, small(t), small(summer), gt, sequence=sequence)
    (root / "notes").mkdir()
    return root


def test_the_shipped_recipes_and_what_follows_from_them(tmp_path):
    assert (
        benchmark.recipe_kind("sim2real") == "sim2real" == benchmark.recipe_kind("sim2real-large")
    )
    assert benchmark.recipe_kind("cpu") == "benchmark"
    with pytest.raises(ConfigError, match="a sim2real recipe, not a benchmark's: .*--real FOLDER"):
        benchmark.load_recipe("sim2real")
    r = sim2real.load("sim2real")
    assert [v.name for v in r.variants] == ["sim", "sim-augment", "sim-wide"] and r.seeds == [
        0,
        1,
        2,
    ]
    data = sim2real.datasets(r, tmp_path)  # sim and sim-augment share their data
    assert len(data) == 2 and all(re.fullmatch(r"[0-9a-f]{12}", p.name) for p in data)
    wide = sim2real.variant_data(r, r.variants[2])
    assert (wide.conditions, wide.randomize, wide.randomization) == ([], 8, "wide")
    runs = sim2real.runs(r, tmp_path)
    assert [x.folder.name for x in runs[:4]] == ["sim-s0", "sim-s1", "sim-s2", "sim-augment-s0"]
    assert runs[0].data == runs[3].data != runs[6].data
    plain, augmented = (sim2real.train_config(r, r.variants[k], 2) for k in (0, 1))
    assert (plain.modality, plain.seed, plain.data.image_size) == ("appearance", 2, (64, 48))
    assert (plain.appearance.iterations, plain.appearance.lr) == (280, 3e-4)
    assert not plain.augment.enabled and augmented.augment.enabled
    large = sim2real.load("sim2real-large")
    assert sim2real.train_config(large, large.variants[0], 0).data.image_size == (96, 72)
    runs = sim2real.runs(large, tmp_path)
    assert len(runs) == 27 and runs[0].folder.name == "sim-w2020-s0" and runs[0].label == "2020:0"
    assert runs[0].data.relative_to(tmp_path / "data").parts[1:] == ("world-2020", "data")


@pytest.mark.parametrize(
    "text, match",
    [
        ('[[variants]]\nname = "a"\n[[variants]]\nname = "a"\n', "unique names"),
        ('[[variants]]\nname = "baselines"\n', "variant name 'baselines'"),
        ('[[variants]]\nname = "a b"\n', "variant name 'a b'"),
        ("seeds = []\n", "non-empty list of distinct seeds"),
        ('[[variants]]\nname = "s"\ntrain = {modality = "structure"}\n', "appearance runs only"),
        ('[[variants]]\nname = "s"\ntrain = {no_such_key = 1}\n', "variant s: unknown key"),
        ('[[variants]]\nname = "s"\ndata = {spacing = -1.0}\n', r"variant s: data.spacing: -1.0"),
        ("[data]\nconditions = []\n", "conditions is empty and data.randomize is 0"),
        ('kind = "other"\n', "kind: 'other' is not one of"),
    ],
)
def test_bad_recipes_name_the_problem(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(('kind = "sim2real"\n' if "kind" not in text else "") + text)
    with pytest.raises(ConfigError, match=match):
        sim2real.load(path)


def _log_since(out, start):
    return (out / "log.txt").read_text()[start:]


def test_a_small_study_end_to_end(real, tmp_path, capsys):
    recipe = tmp_path / "small.toml"
    recipe.write_text(SMALL)
    out = tmp_path / "study"
    args = ["benchmark", str(recipe), "--real", str(real), "--out", str(out)]
    assert cli(args) == 0
    report = (out / "report" / "report.md").read_text()
    results = json.loads((out / "report" / "results.json").read_text())
    assert len(list((out / "data").iterdir())) == 1  # the two variants share one dataset
    for title in ("## Recall@1 [%]", "## Recall@5 [%]", "## AP", "## Verdicts", "## Time"):
        assert title in report, title
    assert "| method | autumn | night |" in report and "4000 resamples" in report
    assert re.search(r"Ran on .+ \(\d+ cores, 2 workers\); total time \d+ s", report)
    assert list(results["methods"]) == list(ROWS) and list(results["sets"]) == list(SETS)
    for name, row in results["methods"].items():
        for s, values in row["sets"].items():
            assert set(values) == {"recall@1", "recall@5", "ap"}
            for metric, v in values.items():
                assert len(v) == (1 if row["kind"] == "baseline" else 2), (name, s, metric)
                # (AP by the trapezoid: 1 within rounding)
                assert all(math.isfinite(x) and 0 <= x <= 1 + 1e-9 for x in v.values()), (name, s)
        if name.startswith(("SeqSLAM", "Multi-Process")):  # only on the sequence
            assert list(row["sets"]) == ["autumn"] and name in results["sets"]["night"]["not_run"]
        else:
            assert list(row["sets"]) == list(SETS), name
    assert "SeqSLAM (ds 5) on night: not run: the query and reference sets are not" in report
    for s in SETS:
        ran = [n for n in ROWS[3:] if n not in results["sets"][s]["not_run"]]
        for variant in ("sim", "sim-lr"):
            against = results["verdicts"][s][variant]
            assert [c["against"] for c in against] == ["random-init", *ran]
            for c in against:  # two seeds: no verdict, whatever the interval
                for metric in ("recall@1", "ap"):
                    assert c[metric]["verdict"] == "not shown (2 seeds)", (s, variant, c)
                    assert c[metric]["low"] <= c[metric]["difference"] <= c[metric]["high"]
            for other in ("random-init", "NetVLAD"):
                assert re.search(
                    rf"\| {variant} \| {other} \| [+-]\d+\.\d \[[+-]\d+\.\d, [+-]\d+\.\d\] \| "
                    r"not shown \(2 seeds\) \| [+-]\d\.\d{3} \[[+-]\d\.\d{3}, [+-]\d\.\d{3}\] \|",
                    report,
                ), (s, variant, other)
    _again_the_same(args, out, report)
    _an_evaluation_lost_is_redone(args, out, results)
    _bad_input_is_refused(recipe, real, tmp_path, capsys)


def _again_the_same(args, out, report):
    """Run again: every step skipped, the same report; --report-only: the same again."""
    start = len(_log_since(out, 0))
    assert cli(args) == 0
    log = _log_since(out, start)
    assert log.count("done before") == 1 + 1 + 2 * 3, log  # generate, train, 2 sets x 3
    assert "training on" not in log
    assert (out / "report" / "report.md").read_text() == report
    (out / "report" / "report.md").unlink()
    assert cli([*args, "--report-only"]) == 0
    assert (out / "report" / "report.md").read_text() == report


def _an_evaluation_lost_is_redone(args, out, results):
    (out / "eval" / "night" / "sim-lr" / "metrics.json").unlink()
    assert cli([*args, "--report-only"]) == 2  # not evaluated yet
    start = len(_log_since(out, 0))
    assert cli(args) == 0
    log = _log_since(out, start)
    assert log.count("done before") == 1 + 1 + 2 * 3 - 1 and "evaluate night: sim-lr\n" in log
    again = json.loads((out / "report" / "results.json").read_text())
    assert {k: v for k, v in again.items() if k != "seconds"} == {
        k: v for k, v in results.items() if k != "seconds"
    }


def _bad_input_is_refused(recipe, real, tmp_path, capsys):
    """Each refused with exit 2 and one line naming the problem, before anything is written."""
    out = tmp_path / "refused"
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    black = [np.zeros((8, 8, 3), np.uint8)]
    write_image_set(broken / "set", black, black, [[0]])
    (broken / "set" / "ground_truth_new.npy").write_bytes(b"not a ground truth")
    capsys.readouterr()
    for args, message in (
        ([str(recipe)], "a sim2real recipe needs --real FOLDER"),
        (["tiny", "--real", str(real)], "--real FOLDER is for a sim2real recipe"),
        ([str(recipe), "--real", str(empty)], "no image set here"),
        ([str(recipe), "--real", str(broken)], "ground_truth_new.npy: unreadable ground truth"),
        ([str(recipe), "--real", str(tmp_path / "gone")], "no such folder"),
    ):
        assert cli(["benchmark", *args, "--out", str(out)]) == 2, args
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (args, err)
        assert not out.exists(), args
    args = ["benchmark", str(recipe), "--real", str(real), "--out", str(out), "--report-only"]
    assert cli(args) == 2
    assert "no study in this folder" in capsys.readouterr().err
