"""`structvpr benchmark`: the tiny recipe end to end, cut in the middle of training and resumed."""

import dataclasses
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.config import dumps_toml
from core.errors import ConfigError, DataError
from core.files import write_npz
from structvpr import benchmark
from structvpr.benchmark import jobs as bench_jobs
from structvpr.benchmark import recipe as bench_recipe
from structvpr.cli import main as cli


def _log_since(out, start):
    """DIR/log.txt from character `start` on: what the benchmark logged since."""
    return (out / "log.txt").read_text()[start:]


def test_tiny_benchmark_resumes_after_a_kill_and_reports_the_findings(tmp_path):
    out = tmp_path / "bench"
    # killed (SIGKILL) in the middle of training: at the second run's first checkpoint
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "structvpr.cli",
            "benchmark",
            "tiny",
            "--out",
            str(out),
            "--workers",
            "1",
        ],
        stdout=subprocess.PIPE,  # the command line logs progress to stdout
        text=True,
    )
    seen = 0
    last = out / "runs" / "structure-so-s0" / "structure" / "last.pt"
    for line in proc.stdout:
        seen += "] it 4/" in line
        # the longest runs first: concat-s0 and concat-s1 (appearance, structure, composite
        # each), then structure-so-s0
        if seen == 7:
            deadline = time.time() + 60
            while not last.is_file() and time.time() < deadline:  # its first checkpoint
                time.sleep(0.005)
            proc.kill()
            break
    proc.wait()
    assert seen == 7 and not (out / "report").exists()
    start = len(_log_since(out, 0))  # the log of the killed run, kept
    report = benchmark.main("tiny", out, overrides={"workers": 1})
    assert "[structure] resumed at iteration" in _log_since(out, start)  # the killed run
    recipe = benchmark.load_recipe("tiny")
    for run in recipe.runs:
        for seed in recipe.seeds:
            assert (bench_recipe.run_dir(out, run, seed) / "model.pt").is_file()
    # runs on the concat run's branches trained only their compound stage
    assert not (out / "runs" / "weighted-s0" / "appearance").exists()
    assert (out / "runs" / "concat-gt-s1" / "structure" / "best.pt").is_file()
    text = report.read_text()
    results = json.loads((out / "report" / "results.json").read_text())
    assert "## The paper's findings" in text and "Reconstruction quality per condition" in text
    claims = {f["claim"].split(" (")[0]: f["verdict"] for f in results["findings"]}
    assert (
        "binary occupancy is the best grid" in claims
        and "concatenation is the best fusion" in claims
    )
    # two seeds: no statistical finding is decided, whatever its interval; the measured one is
    measured = "stereo-dso keeps tracking under every condition"
    assert {v for c, v in claims.items() if c != measured} == {"not shown (2 seeds)"}, claims
    assert claims[measured] in ("holds", "does not hold")
    for f in results["findings"]:
        if f["claim"].startswith("concat beats NetVLAD"):
            assert re.search(
                r"concat − NetVLAD [+-]\d+\.\d points \[[+-]\d+\.\d, [+-]\d+\.\d\] R@1",
                f["figures"],
            )
    for name in (
        "concat",
        "weighted",
        "appearance",
        "structure-bo",
        "structure-so",
        "structure-gt",
        "concat-gt",
        "linear-16",
        "NetVLAD",
        "DenseVLAD",
        "Multi-Process Fusion",
    ):
        assert results["methods"][name]["seeds"] == [0, 1], name
    assert set(results["dimension"]) == {"ours linear", "ours PCA", "NetVLAD PCA"}
    assert (out / "report" / "dimension.png").is_file()
    # run again from the command line: nothing to do, the same tables, exit status 0
    before = {k: v for k, v in results.items() if k != "seconds"}
    start = len(_log_since(out, 0))
    assert cli(["benchmark", "tiny", "--out", str(out), "--workers", "1"]) == 0
    again = json.loads((out / "report" / "results.json").read_text())
    assert {k: v for k, v in again.items() if k != "seconds"} == before
    assert "training on" not in _log_since(out, start)
    # the soft-occupancy grids change (as after a change to the reconstruction): the runs that
    # read them train again, the others are kept, and every seed is evaluated again
    kept = {p.parent.name: p.read_bytes() for p in (out / "runs").glob("*/model.pt")}
    grid = sorted((out / "data").glob("*/grids/so_*.npz"))[0]
    with np.load(grid) as f:
        arrays = dict(f)
    arrays["value"] = arrays["value"] * 0.5
    write_npz(grid, **arrays)
    start = len(_log_since(out, 0))
    benchmark.main("tiny", out, overrides={"workers": 1})
    log = _log_since(out, start)
    now = {p.parent.name: p.read_bytes() for p in (out / "runs").glob("*/model.pt")}
    changed = sorted(k for k in kept if now[k] != kept[k])
    assert changed == ["structure-so-s0", "structure-so-s1"], changed
    assert log.count("training it again from the start") == 2
    assert (
        sum(
            "benchmark tiny: [" in m and "] evaluate seed" in m and "done before" not in m
            for m in log.splitlines()
        )
        == 2
    )
    # another recipe into the same folder is refused
    with pytest.raises(DataError, match="another recipe"):
        benchmark.main("tiny", out, overrides={"seeds": [3]})


def test_recipe_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[runs]]\nname = "a"\nbranches_from = "b"\n\n[[runs]]\nname = "b"\n')
    with pytest.raises(ConfigError, match="branches_from 'b' must name a run listed before it"):
        benchmark.load_recipe(bad)
    bad.write_text('[[runs]]\nname = "a"\ngrid = "xyz"\n')
    with pytest.raises(ConfigError, match="grid: 'xyz' is not one of"):
        benchmark.load_recipe(bad)
    bad.write_text('[[runs]]\nname = "a"\ngrid_shape = [16, 16]\n')
    with pytest.raises(
        ConfigError, match=r"run a: grid_shape \[16, 16\] is not three voxel counts"
    ):
        benchmark.load_recipe(bad)
    assert cli(["benchmark", "no-such-recipe", "--out", str(tmp_path / "o")]) == 2


def test_a_recipe_extends_another_table_by_table(tmp_path):
    (tmp_path / "base.toml").write_text(
        'name = "base"\nseeds = [0, 1]\n[train]\nval_every = 40\n'
        "appearance = {iterations = 280, lr = 3e-4}\n"
        '[data]\ndistance = 600.0\n[[runs]]\nname = "concat"\n'
        '[[runs]]\nname = "mlp"\nfusion = "mlp"\n'
    )
    study = tmp_path / "study.toml"
    study.write_text(
        'extends = "base.toml"\nname = "study"\n[train]\nappearance = {iterations = 40}\n'
        '[[runs]]\nname = "x3"\n'
    )
    r = benchmark.load_recipe(study)
    assert (r.name, r.seeds, r.data.distance) == ("study", [0, 1], 600.0)
    # a table merges key by key, inline tables too; a list (the runs) is replaced whole
    assert r.train == {"val_every": 40, "appearance": {"iterations": 40, "lr": 3e-4}}
    assert [x.name for x in r.runs] == ["x3"]
    (tmp_path / "base.toml").write_text('extends = "study.toml"\n')
    with pytest.raises(ConfigError, match="base.toml: extends study.toml, which extends it again"):
        benchmark.load_recipe(study)
    study.write_text('extends = ["base.toml"]\n')
    with pytest.raises(
        ConfigError, match=r"study.toml: extends: expected a file name, got \['base.toml'\]"
    ):
        benchmark.load_recipe(study)
    study.write_text('extends = "gone.toml"\n')
    with pytest.raises(ConfigError, match="study.toml: extends .*gone.toml, which does not exist"):
        benchmark.load_recipe(study)


def test_a_run_overrides_the_preset_key_by_key(tmp_path):
    r = benchmark.load_recipe("cpu-budget")
    base, long = (
        bench_recipe.train_config(r, r.runs[0], 2, tmp_path),
        bench_recipe.train_config(r, r.runs[2], 2, tmp_path),
    )
    assert (base.composite.iterations, long.composite.iterations) == (40, 320)
    assert long.composite.lr == base.composite.lr == 1.5e-4  # the recipe's [train], kept
    assert long.composite.batch_size == base.composite.batch_size == 12  # the preset's, kept
    assert (
        long.appearance.iterations == base.appearance.iterations == 280
    )  # only the compound stage grows
    assert long.seed == 2 and long.data.grid == "bo_b40x40x20_s16x16x8_n10_stereo-dso"
    cpu = benchmark.load_recipe("cpu")
    assert (
        bench_recipe.train_config(cpu, cpu.runs[0], 2, tmp_path) == base
    )  # it shares cpu's concat runs
    for study in ("cpu-budget", "cpu-images", "cpu-grids"):  # the studies extend cpu: on its data
        s = benchmark.load_recipe(study)
        assert (cpu.data, cpu.split, cpu.grids, cpu.train) == (s.data, s.split, s.grids, s.train), (
            study
        )
    images = benchmark.load_recipe("cpu-images")
    assert bench_recipe.train_config(images, images.runs[0], 0, tmp_path).data.image_size == (
        96,
        72,
    )


def test_a_run_on_its_own_grid_shape_reads_its_own_grids_and_trains_its_structure_stage(tmp_path):
    from structvpr.benchmark.scores import method_key
    from structvpr.benchmark.tables import own_shapes

    r = benchmark.load_recipe("cpu-grids")
    assert own_shapes(r) == " (concat-24: 24x24x12, concat-32: 32x32x16, concat-gt-32: 32x32x16)"
    assert own_shapes(benchmark.load_recipe("cpu")) == ""
    runs = {x.name: x for x in r.runs}
    cfg = {n: bench_recipe.train_config(r, x, 0, tmp_path) for n, x in runs.items()}
    assert cfg["concat"].data.grid == "bo_b40x40x20_s16x16x8_n10_stereo-dso"  # the recipe's [grids]
    assert cfg["concat-32"].data.grid == "bo_b40x40x20_s32x32x16_n10_stereo-dso"
    assert cfg["concat-gt-32"].data.grid == "bo_b40x40x20_s32x32x16_n10_gt"
    # every grid a run reads is voxelized, each once
    assert [s.name for s in bench_recipe.grid_specs(r)] == [
        "bo_b40x40x20_s16x16x8_n10_stereo-dso",
        "bo_b40x40x20_s24x24x12_n10_stereo-dso",
        "bo_b40x40x20_s32x32x16_n10_stereo-dso",
        "bo_b40x40x20_s16x16x8_n10_gt",
        "bo_b40x40x20_s32x32x16_n10_gt",
    ]
    # another shape is another grid: the structure stage trains again, only appearance is reused
    own = {n: bench_jobs.own_iterations(r, runs[n], cfg[n]) for n in runs}
    assert (
        own["concat-32"]
        == cfg["concat-32"].structure.iterations + cfg["concat-32"].composite.iterations
    )
    same = dataclasses.replace(runs["concat-32"], name="concat-again", grid_shape=(16, 16, 8))
    assert bench_jobs.own_iterations(r, same, cfg["concat"]) == cfg["concat"].composite.iterations
    # and its structure stage gets a row of its own, not the recipe shape's structure-bo
    stage = {
        "kind": "ours",
        "meta": {"run": str(tmp_path / "runs" / "concat-32-s0"), "stage": "structure"},
    }
    assert method_key("x", stage, r.runs) == "structure-bo-32x32x16"
    stage["meta"]["run"] = str(tmp_path / "runs" / "concat-s0")
    assert method_key("x", stage, r.runs) == "structure-bo"


def test_every_shipped_recipe_resolves_to_valid_configs(tmp_path):
    from eval.config import load_config as load_eval_config

    for path in sorted(bench_recipe.RECIPES.glob("*.toml")):
        if bench_recipe.recipe_kind(path) != "benchmark":  # sim2real's: tests/test_sim2real.py
            continue
        r = benchmark.load_recipe(path.stem)
        assert r.name == path.stem
        for run in r.runs:  # a mistyped or misplaced key raises here
            cfg = bench_recipe.train_config(r, run, r.seeds[0], tmp_path)
            assert cfg.data.grid.startswith(f"{'bo' if run.grid == 'gt' else run.grid}_b")
        ecfg = load_eval_config(
            r.eval_preset or None,
            {**r.eval, "runs": [], "data": str(tmp_path), "out": str(tmp_path / "eval")},
        )
        if path.stem == "cpu":  # the image baselines see the images our 2D branch sees
            assert (
                tuple(ecfg.netvlad["image_size"][::-1])
                == tuple(ecfg.mpf["cnn_size"][::-1])
                == tuple(cfg.data.image_size)
                == (64, 48)
            )


def test_benchmark_on_a_local_ray_cluster_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    text = (bench_recipe.RECIPES / "tiny.toml").read_text()
    text = (
        text.replace("seeds = [0, 1]", "seeds = [0]")
        .replace("distance = 70.0", "distance = 50.0")
        .replace(
            'conditions = ["summer-sun", "winter-snow", "dusk+moved-cars"]',
            'conditions = ["summer-sun", "winter-snow"]',
        )
    )
    # precision pinned: `auto` times bf16 against fp32, and at these tiny shapes the answer can
    # flip with the load of the machine (each answer is reproducible, the two are not equal)
    text = text.replace("[train]\n", '[train]\nprecision = "fp32"\n')
    text = (
        text[: text.index("[[runs]]")]
        + '[[runs]]\nname = "concat"\n\n[eval]\nbaselines = ["seqslam"]\n'
        'seqslam_lengths = [5]\ndims = [8]\ntrain_frames = 10\nprecision = "fp32"\n'
    )
    (tmp_path / "small.toml").write_text(text)
    local = benchmark.main(tmp_path / "small.toml", tmp_path / "local", overrides={"workers": 1})
    on_ray = benchmark.main(
        tmp_path / "small.toml", tmp_path / "ray", overrides={"workers": 2, "ray": "auto"}
    )
    for name in ("report.md", "results.json"):
        a = (local.parent / name).read_text().replace(str(tmp_path / "local"), "DIR")
        b = (on_ray.parent / name).read_text().replace(str(tmp_path / "ray"), "DIR")
        if name == "results.json":
            a, b = ({k: v for k, v in json.loads(x).items() if k != "seconds"} for x in (a, b))
        else:
            a, b = (x[: x.index("## Time")] for x in (a, b))
        assert a == b, name
    assert (tmp_path / "local" / "runs" / "concat-s0" / "model.pt").read_bytes() == (
        tmp_path / "ray" / "runs" / "concat-s0" / "model.pt"
    ).read_bytes()


def test_runs_train_after_the_runs_whose_branches_they_reuse():
    R = bench_recipe.RunRecipe
    runs = [R("a"), R("b", branches_from="a"), R("c", branches_from="b"), R("d")]
    assert [[x.name for x in w] for w in bench_jobs.waves(runs)] == [["a", "d"], ["b"], ["c"]]
    cpu = benchmark.load_recipe("cpu")
    assert [len(w) for w in bench_jobs.waves(cpu.runs)] == [3, 7]


def test_a_recipe_without_the_dimension_study_reports_no_dimension_section(tiny_dataset, tmp_path):
    from structvpr.benchmark.report import write

    recipe = benchmark.BenchmarkRecipe(seeds=[0, 1, 2])
    pair = {"query": "a", "database": "b", "status": "ok"}
    # seed 2 scored no pair: said in the report, not silently dropped; Recall@1 and AP differ so
    # that swapped columns show
    for seed, ap, status in ((0, 0.5, "ok"), (1, 0.7, "ok"), (2, 0.9, "no true matches")):
        ours = {
            "kind": "ours",
            "meta": {"run": str(tmp_path / "runs" / f"concat-s{seed}"), "stage": None},
            "mean": {"pairs": int(status == "ok"), "ap": ap, "recall": {"1": ap + 0.2}},
            "pairs": [{**pair, "ap": ap, "recall": {"1": ap + 0.2}, "status": status}],
        }
        m = {
            "methods": {f"concat [concat-s{seed}]": ours},
            "pairs": [["a", "b"]],
            "traversals": ["a", "b"],
            "frames": {"a": 10, "b": 10},
        }
        (tmp_path / "eval" / f"seed-{seed}").mkdir(parents=True)
        (tmp_path / "eval" / f"seed-{seed}" / "metrics.json").write_text(json.dumps(m))
    (tmp_path / "data").symlink_to(tiny_dataset, target_is_directory=True)  # read only
    report = write(recipe, tmp_path)
    text = Path(report).read_text()
    assert "| concat | 80.0 ± 14.1 | 0.600 ± 0.141 | 2 |" in text
    assert "Runs that scored no pair (left out of their rows): concat (seed 2)." in text
    assert (
        "Descriptor dimension" not in text and not (tmp_path / "report" / "dimension.png").exists()
    )
    results = json.loads((tmp_path / "report" / "results.json").read_text())
    assert results["methods"]["concat"]["seeds"] == [0, 1]


# -- the findings on hand-made rows ---------------------------------------------------------------


def _row(kind, r1, ap=None, seeds=(0, 1, 2), world="", jitter=0.01):
    """A report row: per-pair values, the same on every seed but for a small seed-dependent
    jitter (a deterministic baseline: seeds=(None,), no jitter)."""

    def score(values):
        return {
            world: {
                s: {
                    (world, f"q{i}", "db"): v + (jitter * s if s is not None else 0.0)
                    for i, v in enumerate(values)
                    if v is not None
                }
                for s in seeds
            }
        }

    return {
        "kind": kind,
        "r1": score(r1),
        "ap": score(r1 if ap is None else ap),
        "seeds": [(world, s) for s in seeds],
        "empty": [],
    }


def _verdict(rows, start, dims=None, recon=None, backend="stereo-dso"):
    from structvpr.benchmark.findings import findings

    found = findings(rows, dims or {}, recon or {}, list(rows), backend)
    return next((v, f) for c, v, f in found if c.startswith(start))


def test_the_grid_and_fusion_findings_hold_do_not_hold_and_are_not_shown():
    hi, lo, mid = [0.8, 0.7, 0.9, 0.6], [0.6, 0.5, 0.7, 0.4], [0.81, 0.69, 0.88, 0.62]
    rows = {
        "structure-bo": _row("ours", hi, ap=hi),
        "structure-so": _row("ours", lo, ap=lo),
        "structure-ptc": _row("ours", lo, ap=lo),
    }
    assert _verdict(rows, "binary occupancy")[0] == "holds"
    rows["structure-ptc"] = _row("ours", hi, ap=[0.9, 0.8, 1.0, 0.7])
    assert _verdict(rows, "binary occupancy")[0] == "does not hold"
    rows["structure-ptc"] = _row("ours", mid, ap=mid)
    verdict, figures = _verdict(rows, "binary occupancy")
    assert verdict == "not shown" and "structure-bo − structure-ptc" in figures and "mAP" in figures
    one = {
        k: _row("ours", hi if k == "structure-bo" else lo, seeds=(0,))
        for k in ("structure-bo", "structure-so")
    }
    assert _verdict(one, "binary occupancy")[0] == "not shown (1 seed)"

    rows = {
        "concat": _row("ours", hi),
        "weighted": _row("ours", mid),
        "appearance": _row("ours", lo),
        "structure-bo": _row("ours", lo),
    }
    assert _verdict(rows, "concat beats both single modalities")[0] == "holds"
    assert _verdict(rows, "concatenation is the best fusion")[0] == "not shown"
    rows["appearance"] = _row("ours", [0.9, 0.8, 1.0, 0.7])
    assert _verdict(rows, "concat beats both single modalities")[0] == "does not hold"
    rows["weighted"] = _row("ours", lo)
    assert _verdict(rows, "concatenation is the best fusion")[0] == "holds"


def test_concat_against_a_baseline_and_the_named_non_inferiority_margin():
    base = [0.80, 0.70, 0.90, 0.60]
    rows = {
        "concat": _row("ours", base, jitter=0.002),
        "NetVLAD": _row("baseline", [v + 0.012 for v in base], seeds=(None,)),
        "SeqSLAM 5 m": _row("sequence", [v - 0.1 for v in base], seeds=(None,)),
    }
    assert _verdict(rows, "concat beats SeqSLAM 5 m")[0] == "holds"
    assert _verdict(rows, "concat beats NetVLAD")[0] == "does not hold"
    verdict, figures = _verdict(
        rows, "concat is at least as good as the best single-image baseline (NetVLAD)"
    )
    assert verdict == "holds" and figures.startswith("concat − NetVLAD -1.0 points [-1.2, -0.8]")
    from structvpr.benchmark.findings import findings

    claim = next(
        c for c, _, _ in findings(rows, {}, {}, list(rows)) if c.startswith("concat is at least")
    )
    assert "margin of 2 points" in claim
    rows["NetVLAD"] = _row("baseline", [v + 0.05 for v in base], seeds=(None,))
    assert _verdict(rows, "concat is at least as good")[0] == "does not hold"
    del rows["concat"]
    assert not [
        c for c, _, _ in findings(rows, {}, {}, list(rows)) if c.startswith("concat is at least")
    ]


def test_the_every_pair_finding_counts_no_missing_pair_and_is_never_vacuous():
    rows = {
        "concat": _row("ours", [0.9, 0.6, 0.5, 0.7]),
        "appearance": _row("ours", [0.8, 0.5, 0.6, 0.6]),
        "NetVLAD": _row("baseline", [0.7, 0.5, 0.4, None], seeds=(None,)),
        "Multi-Process Fusion": _row("baseline", [0.7, 0.8, 0.4, 0.9], seeds=(0, 1, 2)),
    }
    verdict, figures = _verdict(rows, "the composite (concat) wins on every traversal pair")
    assert verdict == "does not hold"
    assert figures == (
        "ahead of every other method beyond the interval on 1 of 4 pairs, behind one on 3, "
        "undecided on 0; ahead of concat beyond the interval: Multi-Process Fusion on 2, "
        "appearance on 1"
    )
    rows["concat"] = _row("ours", [0.95, 0.9, 0.9, 0.95])
    # NetVLAD did not score the last pair: left out there, not counted as 0
    assert _verdict(rows, "the composite (concat) wins")[0] == "holds"
    assert _verdict({"concat": rows["concat"]}, "the composite (concat) wins") == (
        "not measured",
        "no other method to compare",
    )
    empty = {"concat": _row("ours", []), "appearance": _row("ours", [])}
    assert _verdict(empty, "the composite (concat) wins") == ("not measured", "no pairs scored")
    two = {
        k: _row("ours", v, seeds=(0, 1))
        for k, v in (("concat", [0.9, 0.9]), ("appearance", [0.1, 0.1]))
    }
    assert _verdict(two, "the composite (concat) wins")[0] == "not shown (2 seeds)"


def test_the_dimension_finding_needs_a_lead_that_grows_beyond_its_interval():
    def dims(ours64, ours512, seeds=(0, 1, 2)):
        def pt(v):
            return {"": {s: {"mean": v + 0.005 * s} for s in seeds}}

        return {
            "ours linear": {
                64: {"ap": pt(ours64), "r1": pt(0.5)},
                512: {"ap": pt(ours512), "r1": pt(0.5)},
            },
            "NetVLAD PCA": {
                64: {"ap": pt(0.4), "r1": pt(0.5)},
                512: {"ap": pt(0.5), "r1": pt(0.5)},
            },
        }

    assert (
        _verdict({}, "the composite's advantage", dims(0.6, 0.55))[0] == "holds"
    )  # +50 % at 64, +10 % at 512
    assert (
        _verdict({}, "the composite's advantage", dims(0.3, 0.3))[0] == "does not hold"
    )  # behind at 64
    assert (
        _verdict({}, "the composite's advantage", dims(0.44, 0.6))[0] == "does not hold"
    )  # it shrinks
    assert (
        _verdict({}, "the composite's advantage", dims(0.6, 0.55, seeds=(0,)))[0]
        == "not shown (1 seed)"
    )
    assert _verdict({}, "the composite's advantage", dims(0.6, 0.55))[1].endswith(
        "+39.5 % [+39.0, +40.0]"
    )  # seeds 0 and 2 alone


def test_the_hard_and_reconstruction_findings():
    rows = {"appearance": _row("ours", [0.95, 0.5, 0.9])}
    verdict, figures = _verdict(rows, "the benchmark is hard")
    assert verdict == "holds" and figures.startswith("51.0 % [50.0, 52.0] on q1 × db")
    assert (
        _verdict({"appearance": _row("ours", [0.95, 0.97])}, "the benchmark is hard")[0]
        == "does not hold"
    )
    assert (
        _verdict({"appearance": _row("ours", [0.7, 0.9], jitter=0.1)}, "the benchmark is hard")[0]
        == "not shown"
    )
    q = {"condition": "sun", "frames": 10, "tracked_fraction": 1.0, "drift": 0.0}
    recon = {("", "a"): q, ("", "b"): {**q, "condition": "night", "drift": 0.019}}
    assert _verdict({}, "colmap keeps tracking", recon=recon, backend="colmap") == (
        "holds",
        "every condition",
    )
    recon[("", "b")]["drift"] = None  # not measured: a failure, where 0.0 is not
    assert _verdict({}, "colmap keeps tracking", recon=recon, backend="colmap") == (
        "does not hold",
        "fails on night",
    )


def test_a_recipe_of_several_worlds_runs_each_in_its_folder_and_the_report_pools_them(
    tiny_dataset, tmp_path
):
    from simworld import recipe as world_recipes

    recipe = tmp_path / "two.toml"
    recipe.write_text(
        'name = "two"\nseeds = [0, 1, 2]\n[data]\nworld = "tiny"\nworld_seeds = [7, 9]\n'
        'drive_seeds = [0, 11]\n[[runs]]\nname = "concat"\n'
    )
    r = benchmark.load_recipe(recipe)
    ws = bench_recipe.worlds(r, tmp_path / "out")
    assert [(w.label, w.root.name, w.world_seed, w.drive_seed) for w in ws] == [
        ("world 7", "world-7", 7, 0),
        ("world 9", "world-9", 9, 11),
    ]
    assert (
        world_recipes.load(bench_jobs.world_recipe(r.data.world, ws[1])).seed == 9
    )  # the tiny world, reseeded
    assert (
        bench_jobs.world_recipe(
            "tiny", bench_recipe.worlds(benchmark.load_recipe("tiny"), tmp_path)[0]
        )
        == "tiny"
    )  # one world: as named
    for bad, match in (
        ("drive_seeds = [0]", "one drive seed per world seed"),
        ("world_seeds = [7, 7]\ndrive_seeds = []", "repeats a world"),
    ):
        recipe.write_text(
            f'name = "two"\n[data]\nworld_seeds = [7, 9]\n{bad}\n'.replace(
                "world_seeds = [7, 9]\nworld_seeds", "world_seeds"
            )
        )
        with pytest.raises(ConfigError, match=match):
            benchmark.load_recipe(recipe)
    # the report of a finished folder from its stored metrics: concat ahead in world 7 only
    out = tmp_path / "out"  # no stage is run: --report-only reads what is there
    (out / "recipe.toml").write_text(dumps_toml(dataclasses.asdict(r)))
    pairs = [["a", "b"], ["a", "c"], ["b", "c"]]
    for w, lift in zip(ws, (0.2, -0.05)):
        w.root.mkdir(parents=True, exist_ok=True)
        (w.root / "data").symlink_to(tiny_dataset, target_is_directory=True)  # read only
        for seed in r.seeds:

            def method(kind, name, v):
                return {
                    "kind": kind,
                    "meta": {"run": str(w.root / "runs" / f"{name}-s{seed}"), "stage": None},
                    "pairs": [
                        {
                            "query": q,
                            "database": d,
                            "status": "ok",
                            "ap": v + 0.01 * k,
                            "recall": {"1": v + 0.02 * k + 0.01 * seed},
                        }
                        for k, (q, d) in enumerate(pairs)
                    ],
                }

            m = {
                "methods": {
                    "concat": method("ours", "concat", 0.5 + lift),
                    "NetVLAD": method("baseline", "netvlad", 0.5),
                },
                "pairs": pairs,
                "traversals": ["a", "b", "c"],
                "frames": {"a": 9, "b": 9, "c": 9},
            }
            (w.root / "eval" / f"seed-{seed}").mkdir(parents=True)
            (w.root / "eval" / f"seed-{seed}" / "metrics.json").write_text(json.dumps(m))
    assert (
        cli(["benchmark", str(recipe.with_name("none.toml")), "--out", str(out), "--report-only"])
        == 2
    )
    recipe.write_text(dumps_toml(dataclasses.asdict(r)))
    assert cli(["benchmark", str(recipe), "--out", str(out), "--report-only"]) == 0
    text = (out / "report" / "report.md").read_text()
    results = json.loads((out / "report" / "results.json").read_text())
    assert results["methods"]["concat"]["worlds"]["world 7"]["recall@1"][0] == pytest.approx(0.73)
    assert results["methods"]["concat"]["worlds"]["world 9"]["recall@1"][0] == pytest.approx(0.48)
    assert results["methods"]["concat"]["recall@1"][0] == pytest.approx(
        0.605
    )  # the mean of the worlds
    assert "| world 9: a × b |" in text and "world 7: Recall@1 [%]" in text
    # +20 points in one world and -5 in the other: the worlds resampled, no verdict either way
    verdict = next(
        f["verdict"] for f in results["findings"] if f["claim"].startswith("concat beats NetVLAD")
    )
    assert verdict == "not shown"
    (ws[1].root / "eval" / "seed-2" / "metrics.json").unlink()
    assert cli(["benchmark", str(recipe), "--out", str(out), "--report-only"]) == 2
