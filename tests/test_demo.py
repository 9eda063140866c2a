"""`structvpr demo` end to end on a cut-down configuration: every stage's main, chained."""

import json

from _metrics import assert_every_pair_scored

from simworld.traversal import open_dataset
from structvpr.cli import main as cli

TRAIN = """
optimizer = "adam"
checkpoint_every = 4
val_every = 4
[appearance]
iterations = 4
batch_size = 6
[structure]
iterations = 4
batch_size = 6
[composite]
iterations = 4
batch_size = 6
"""
EVAL = """
baselines = ["seqslam"]
seqslam_lengths = [6]
dims = [8]
timing_repeats = 1
"""


def test_demo_runs_every_stage_and_resumes(tmp_path, capsys):
    (tmp_path / "train.toml").write_text(TRAIN)
    (tmp_path / "eval.toml").write_text(EVAL)
    (tmp_path / "demo.toml").write_text(
        'conditions = ["summer-sun", "winter-snow"]\nspacing = 4.0\nresolution = [160, 120]\n'
        f'train_preset = "{tmp_path / "train.toml"}"\neval_preset = "{tmp_path / "eval.toml"}"\n'
        "train = {}\n"
    )  # the preset above as it is, without the demo's own iterations over it
    out = tmp_path / "demo"
    assert cli(["demo", "--out", str(out), "--config", str(tmp_path / "demo.toml")]) == 0
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    # the staged composite run, its two branch stages and SeqSLAM (6 frames at 0.5 m)
    assert_every_pair_scored(
        metrics, ["concat", "appearance", "structure (bo, d_S 9)", "SeqSLAM 3 m"]
    )
    assert (out / "run" / "model.pt").is_file() and (out / "data" / "contact_sheet.png").is_file()
    assert [len(t) for t in open_dataset(out / "data")] == [60, 60]  # 240 m at 4 m
    capsys.readouterr()
    # a second run finds everything done and only evaluates again
    assert cli(["demo", "--out", str(out), "--config", str(tmp_path / "demo.toml")]) == 0
    said = capsys.readouterr().out  # the command line logs progress to stdout
    assert "--- train ---" not in said and "--- evaluate ---" in said
    # and to OUT/log.txt, appended to by every run
    assert (out / "log.txt").read_text().count("demo: --- evaluate ---") == 2


def test_the_demo_changes_the_training_preset_key_by_key():
    from learning.config import load_config
    from structvpr.demo import DemoConfig

    preset, demo = load_config("cpu-small"), load_config("cpu-small", DemoConfig().train)
    assert (demo.appearance.iterations, demo.appearance.batch_size) == (80, 9)
    assert demo.appearance.lr == preset.appearance.lr == 1e-3  # the preset's, kept
    assert demo.composite.lr == preset.composite.lr and demo.mining == preset.mining
    assert (
        load_config("cpu-small", {"mining": {"k_max": 7}}).mining.k_start == preset.mining.k_start
    )
