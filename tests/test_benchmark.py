"""`structvpr benchmark`: the tiny recipe end to end, cut in the middle of training and resumed."""
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from structvpr import benchmark
from structvpr.benchmark_report import compare
from structvpr.cli import main as cli
from structvpr.errors import ConfigError, DataError
from structvpr.files import write_npz


def test_tiny_benchmark_resumes_after_a_kill_and_reports_the_findings(tmp_path, capfd):
    out = tmp_path / "bench"
    # killed (SIGKILL) in the middle of training: at the second run's first checkpoint
    proc = subprocess.Popen([sys.executable, "-m", "structvpr.cli", "benchmark", "tiny", "--out", str(out),
                             "--workers", "1"], stderr=subprocess.PIPE, text=True)
    seen = 0
    last = out / "runs" / "structure-so-s0" / "structure" / "last.pt"
    for line in proc.stderr:
        seen += "] it 4/" in line
        # the longest runs first: concat-s0 and concat-s1 (appearance, structure, composite
        # each), then structure-so-s0
        if seen == 7:
            deadline = time.time() + 60
            while not last.is_file() and time.time() < deadline:    # its first checkpoint
                time.sleep(0.005)
            proc.kill()
            break
    proc.wait()
    assert seen == 7 and not (out / "report").exists()
    lines = []
    capfd.readouterr()
    report = benchmark.main("tiny", out, log=lines.append, overrides={"workers": 1})
    assert "[structure] resumed at iteration" in capfd.readouterr().err     # the killed run
    recipe = benchmark.load_recipe("tiny")
    for run in recipe.runs:
        for seed in recipe.seeds:
            assert (benchmark.run_dir(out, run, seed) / "model.pt").is_file()
    # runs on the concat run's branches trained only their compound stage
    assert not (out / "runs" / "weighted-s0" / "appearance").exists()
    assert (out / "runs" / "concat-gt-s1" / "structure" / "best.pt").is_file()
    text = report.read_text()
    results = json.loads((out / "report" / "results.json").read_text())
    assert "## The paper's findings" in text and "Reconstruction quality per condition" in text
    claims = {f["claim"].split(" (")[0]: f["verdict"] for f in results["findings"]}
    assert "binary occupancy is the best grid" in claims and "concatenation is the best fusion" in claims
    assert all(v in ("holds", "does not hold", "not shown (within the spread)") for v in claims.values())
    for name in ("concat", "weighted", "appearance", "structure-bo", "structure-so", "structure-gt",
                 "concat-gt", "linear-16", "NetVLAD", "DenseVLAD", "Multi-Process Fusion"):
        assert results["methods"][name]["seeds"] == [0, 1], name
    assert set(results["dimension"]) == {"ours linear", "ours PCA", "NetVLAD PCA"}
    assert (out / "report" / "dimension.png").is_file()
    # run again from the command line: nothing to do, the same tables, exit status 0
    before = {k: v for k, v in results.items() if k != "seconds"}
    assert cli(["benchmark", "tiny", "--out", str(out), "--workers", "1"]) == 0
    again = json.loads((out / "report" / "results.json").read_text())
    assert {k: v for k, v in again.items() if k != "seconds"} == before
    assert "training on" not in capfd.readouterr().err
    # the soft-occupancy grids change (as after a change to the reconstruction): the runs that
    # read them train again, the others are kept, and every seed is evaluated again
    kept = {p.parent.name: p.read_bytes() for p in (out / "runs").glob("*/model.pt")}
    grid = sorted((out / "data").glob("*/grids/so_*.npz"))[0]
    with np.load(grid) as f:
        arrays = dict(f)
    arrays["value"] = arrays["value"] * 0.5
    write_npz(grid, **arrays)
    lines.clear()
    benchmark.main("tiny", out, log=lines.append, overrides={"workers": 1})
    err = capfd.readouterr().err
    now = {p.parent.name: p.read_bytes() for p in (out / "runs").glob("*/model.pt")}
    changed = sorted(k for k in kept if now[k] != kept[k])
    assert changed == ["structure-so-s0", "structure-so-s1"], changed
    assert err.count("training it again from the start") == 2
    assert sum(m.startswith("benchmark tiny: [") and "] evaluate seed" in m and "done before" not in m
               for m in lines) == 2
    # another recipe into the same folder is refused
    with pytest.raises(DataError, match="another recipe"):
        benchmark.main("tiny", out, log=lines.append, overrides={"seeds": [3]})


def test_recipe_errors_name_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[runs]]\nname = "a"\nbranches_from = "b"\n\n[[runs]]\nname = "b"\n')
    with pytest.raises(ConfigError, match="branches_from 'b' must name a run listed before it"):
        benchmark.load_recipe(bad)
    bad.write_text('[[runs]]\nname = "a"\ngrid = "xyz"\n')
    with pytest.raises(ConfigError, match="grid 'xyz'"):
        benchmark.load_recipe(bad)
    bad.write_text('[[runs]]\nname = "a"\ngrid_shape = [16, 16]\n')
    with pytest.raises(ConfigError, match=r"run a: grid_shape \[16, 16\] is not three voxel counts"):
        benchmark.load_recipe(bad)
    assert cli(["benchmark", "no-such-recipe", "--out", str(tmp_path / "o")]) == 2


def test_a_recipe_extends_another_table_by_table(tmp_path):
    (tmp_path / "base.toml").write_text(
        'name = "base"\nseeds = [0, 1]\n[train]\nval_every = 40\nappearance = {iterations = 280, lr = 3e-4}\n'
        '[data]\ndistance = 600.0\n[[runs]]\nname = "concat"\n[[runs]]\nname = "mlp"\nfusion = "mlp"\n')
    study = tmp_path / "study.toml"
    study.write_text('extends = "base.toml"\nname = "study"\n[train]\nappearance = {iterations = 40}\n'
                     '[[runs]]\nname = "x3"\n')
    r = benchmark.load_recipe(study)
    assert (r.name, r.seeds, r.data.distance) == ("study", [0, 1], 600.0)
    # a table merges key by key, inline tables too; a list (the runs) is replaced whole
    assert r.train == {"val_every": 40, "appearance": {"iterations": 40, "lr": 3e-4}}
    assert [x.name for x in r.runs] == ["x3"]
    (tmp_path / "base.toml").write_text('extends = "study.toml"\n')
    with pytest.raises(ConfigError, match="base.toml: extends study.toml, which extends it again"):
        benchmark.load_recipe(study)
    study.write_text('extends = ["base.toml"]\n')
    with pytest.raises(ConfigError, match=r"study.toml: extends: expected a file name, got \['base.toml'\]"):
        benchmark.load_recipe(study)
    study.write_text('extends = "gone.toml"\n')
    with pytest.raises(ConfigError, match="study.toml: extends .*gone.toml, which does not exist"):
        benchmark.load_recipe(study)


def test_a_finding_holds_only_beyond_the_spread():
    assert compare([0.90, 0.91, 0.92], [0.80, 0.81, 0.80]) == "holds"
    assert compare([0.80, 0.81, 0.80], [0.90, 0.91, 0.92]) == "does not hold"
    assert compare([0.90, 0.80, 0.85], [0.84, 0.86, 0.85]) == "not shown (within the spread)"
    assert compare([0.9], [0.8]) == "holds"         # deterministic rows: no spread


def test_a_run_overrides_the_preset_key_by_key(tmp_path):
    r = benchmark.load_recipe("cpu-budget")
    base, long = benchmark.train_config(r, r.runs[0], 2, tmp_path), benchmark.train_config(r, r.runs[2], 2, tmp_path)
    assert (base.composite.iterations, long.composite.iterations) == (40, 320)
    assert long.composite.lr == base.composite.lr == 1.5e-4                     # the recipe's [train], kept
    assert long.composite.batch_size == base.composite.batch_size == 12         # the preset's, kept
    assert long.appearance.iterations == base.appearance.iterations == 280      # only the compound stage grows
    assert long.seed == 2 and long.data.grid == "bo_b40x40x20_s16x16x8_n10_stereo-dso"
    cpu = benchmark.load_recipe("cpu")
    assert benchmark.train_config(cpu, cpu.runs[0], 2, tmp_path) == base        # it shares cpu's concat runs
    for study in ("cpu-budget", "cpu-images", "cpu-grids"):     # the studies extend cpu: on its data
        s = benchmark.load_recipe(study)
        assert (cpu.data, cpu.split, cpu.grids, cpu.train) == (s.data, s.split, s.grids, s.train), study
    images = benchmark.load_recipe("cpu-images")
    assert benchmark.train_config(images, images.runs[0], 0, tmp_path).data.image_size == (96, 72)


def test_a_run_on_its_own_grid_shape_reads_its_own_grids_and_trains_its_structure_stage(tmp_path):
    from structvpr.benchmark_report import method_key, own_shapes
    r = benchmark.load_recipe("cpu-grids")
    assert own_shapes(r) == " (concat-24: 24x24x12, concat-32: 32x32x16, concat-gt-32: 32x32x16)"
    assert own_shapes(benchmark.load_recipe("cpu")) == ""
    runs = {x.name: x for x in r.runs}
    cfg = {n: benchmark.train_config(r, x, 0, tmp_path) for n, x in runs.items()}
    assert cfg["concat"].data.grid == "bo_b40x40x20_s16x16x8_n10_stereo-dso"      # the recipe's [grids]
    assert cfg["concat-32"].data.grid == "bo_b40x40x20_s32x32x16_n10_stereo-dso"
    assert cfg["concat-gt-32"].data.grid == "bo_b40x40x20_s32x32x16_n10_gt"
    # every grid a run reads is voxelized, each once
    assert [s.name for s in benchmark.grid_specs(r)] == [
        "bo_b40x40x20_s16x16x8_n10_stereo-dso", "bo_b40x40x20_s24x24x12_n10_stereo-dso",
        "bo_b40x40x20_s32x32x16_n10_stereo-dso", "bo_b40x40x20_s16x16x8_n10_gt", "bo_b40x40x20_s32x32x16_n10_gt"]
    # another shape is another grid: the structure stage trains again, only appearance is reused
    own = {n: benchmark._own_iterations(r, runs[n], cfg[n]) for n in runs}
    assert own["concat-32"] == cfg["concat-32"].structure.iterations + cfg["concat-32"].composite.iterations
    same = dataclasses.replace(runs["concat-32"], name="concat-again", grid_shape=(16, 16, 8))
    assert benchmark._own_iterations(r, same, cfg["concat"]) == cfg["concat"].composite.iterations
    # and its structure stage gets a row of its own, not the recipe shape's structure-bo
    stage = {"kind": "ours", "meta": {"run": str(tmp_path / "runs" / "concat-32-s0"), "stage": "structure"}}
    assert method_key("x", stage, r.runs) == "structure-bo-32x32x16"
    stage["meta"]["run"] = str(tmp_path / "runs" / "concat-s0")
    assert method_key("x", stage, r.runs) == "structure-bo"


def test_every_shipped_recipe_resolves_to_valid_configs(tmp_path):
    from eval.protocol import load_config as load_eval_config
    for path in sorted(benchmark.RECIPES.glob("*.toml")):
        r = benchmark.load_recipe(path.stem)
        assert r.name == path.stem
        for run in r.runs:     # a mistyped or misplaced key raises here
            cfg = benchmark.train_config(r, run, r.seeds[0], tmp_path)
            assert cfg.data.grid.startswith(f"{'bo' if run.grid == 'gt' else run.grid}_b")
        ecfg = load_eval_config(r.eval_preset or None, {**r.eval, "runs": [], "data": str(tmp_path),
                                                        "out": str(tmp_path / "eval")})
        if path.stem == "cpu":      # the image baselines see the images our 2D branch sees
            assert tuple(ecfg.netvlad["image_size"][::-1]) == tuple(ecfg.mpf["cnn_size"][::-1]) \
                == tuple(cfg.data.image_size) == (64, 48)


def test_benchmark_on_a_local_ray_cluster_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    text = (benchmark.RECIPES / "tiny.toml").read_text()
    text = text.replace('seeds = [0, 1]', 'seeds = [0]').replace('distance = 70.0', 'distance = 50.0').replace(
        'conditions = ["summer-sun", "winter-snow", "dusk+moved-cars"]', 'conditions = ["summer-sun", "winter-snow"]')
    # precision pinned: `auto` times bf16 against fp32, and at these tiny shapes the answer can
    # flip with the load of the machine (each answer is reproducible, the two are not equal)
    text = text.replace("[train]\n", '[train]\nprecision = "fp32"\n')
    text = text[:text.index("[[runs]]")] + '[[runs]]\nname = "concat"\n\n[eval]\nbaselines = ["seqslam"]\n' \
        'seqslam_lengths = [5]\ndims = [8]\ntrain_frames = 10\nprecision = "fp32"\n'
    (tmp_path / "small.toml").write_text(text)
    local = benchmark.main(tmp_path / "small.toml", tmp_path / "local", log=lambda *a: None, overrides={"workers": 1})
    on_ray = benchmark.main(tmp_path / "small.toml", tmp_path / "ray", log=lambda *a: None,
                            overrides={"workers": 2, "ray": "auto"})
    for name in ("report.md", "results.json"):
        a = (local.parent / name).read_text().replace(str(tmp_path / "local"), "DIR")
        b = (on_ray.parent / name).read_text().replace(str(tmp_path / "ray"), "DIR")
        if name == "results.json":
            a, b = ({k: v for k, v in json.loads(x).items() if k != "seconds"} for x in (a, b))
        else:
            a, b = (x[:x.index("## Time")] for x in (a, b))
        assert a == b, name
    assert (tmp_path / "local" / "runs" / "concat-s0" / "model.pt").read_bytes() == \
        (tmp_path / "ray" / "runs" / "concat-s0" / "model.pt").read_bytes()


def test_runs_train_after_the_runs_whose_branches_they_reuse():
    R = benchmark.RunRecipe
    runs = [R("a"), R("b", branches_from="a"), R("c", branches_from="b"), R("d")]
    assert [[x.name for x in w] for w in benchmark.waves(runs)] == [["a", "d"], ["b"], ["c"]]
    cpu = benchmark.load_recipe("cpu")
    assert [len(w) for w in benchmark.waves(cpu.runs)] == [3, 7]


def test_the_dimension_finding_needs_a_lead_that_grows():
    from structvpr.benchmark_report import findings

    def verdict(ours64, ours512):
        dims = {"ours linear": {64: {"ap": [ours64], "r1": [0.5]}, 512: {"ap": [ours512], "r1": [0.5]}},
                "NetVLAD PCA": {64: {"ap": [0.4], "r1": [0.5]}, 512: {"ap": [0.5], "r1": [0.5]}}}
        return next(v for claim, v, _ in findings({}, dims, {}, {}) if "grows as dim_f shrinks" in claim)
    assert verdict(0.6, 0.55) == "holds"            # +50 % at 64, +10 % at 512
    assert verdict(0.3, 0.3) == "does not hold"     # behind at both ends, less so at 64: no advantage
    assert verdict(0.44, 0.6) == "does not hold"    # +10 % at 64, +20 % at 512: it shrinks


def test_the_every_pair_finding_names_who_wins_where_the_composite_does_not():
    from structvpr.benchmark_report import findings

    def row(kind, *r1):
        return {"kind": kind, "r1": [0.5], "ap": [0.5], "pairs": {f"p{i}": {"r1": [v]} for i, v in enumerate(r1)}}
    rows = {"concat": row("ours", 0.9, 0.6, 0.5, 0.7), "appearance": row("ours", 0.8, 0.5, 0.6, 0.6),
            "structure-bo": row("ours", 0.5, 0.4, 0.4, 0.4), "NetVLAD": row("baseline", 0.9, 0.5, 0.4, 0.8),
            "Multi-Process Fusion": row("baseline", 0.7, 0.8, 0.4, 0.9)}
    names = list(rows)
    verdict, figures = next((v, f) for claim, v, f in findings(rows, {}, {}, names) if "every traversal pair" in claim)
    assert verdict == "does not hold"
    assert figures == ("best or tied on 1 of 4 pairs; the best on the others: Multi-Process Fusion 2, appearance 1; "
                       "best of the single-image methods (appearance, structure-bo, NetVLAD) on 2")
    rows["concat"] = row("ours", 0.9, 0.9, 0.9, 0.9)
    assert next(v for claim, v, _ in findings(rows, {}, {}, names) if "every traversal pair" in claim) == "holds"


def test_a_recipe_without_the_dimension_study_reports_no_dimension_section(tiny_dataset, tmp_path):
    from structvpr.benchmark_report import write
    recipe = benchmark.BenchmarkRecipe(seeds=[0, 1])
    pair = {"query": "a", "database": "b", "status": "ok", "ap": 0.5, "recall": {"1": 0.6}}
    for seed, ap in ((0, 0.5), (1, 0.7)):
        ours = {"kind": "ours", "meta": {"run": str(tmp_path / "runs" / f"concat-s{seed}"), "stage": None},
                "mean": {"pairs": 1, "ap": ap, "recall": {"1": ap}}, "pairs": [{**pair, "ap": ap}]}
        m = {"methods": {f"concat [concat-s{seed}]": ours},
             "pairs": [["a", "b"]], "traversals": ["a", "b"], "frames": {"a": 10, "b": 10}}
        (tmp_path / "eval" / f"seed-{seed}").mkdir(parents=True)
        (tmp_path / "eval" / f"seed-{seed}" / "metrics.json").write_text(json.dumps(m))
    (tmp_path / "data").symlink_to(tiny_dataset, target_is_directory=True)     # read only
    report = write(recipe, tmp_path, log=lambda *a: None)
    text = Path(report).read_text()
    assert "| concat | 60.0 ± 14.1 | 0.600 ± 0.141 | 2 |" in text
    assert "Descriptor dimension" not in text and not (tmp_path / "report" / "dimension.png").exists()
