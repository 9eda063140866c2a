"""Real Oxford RobotCar data goes through every stage by the same reader: a simulated dataset
reshaped as the real one ships (traversals without models/ or sim/, the SDK's models/ and
extrinsics/ folders elsewhere) runs through reconstruct, voxelize and evaluate with --models."""

import json
import shutil

import numpy as np
import pytest
from _metrics import assert_every_pair_scored

from simworld.traversal import open_dataset
from structvpr.cli import main as cli


@pytest.fixture
def robotcar_shaped(tiny_dataset, tmp_path):
    data, sdk = tmp_path / "data", tmp_path / "sdk"
    for t in open_dataset(tiny_dataset):
        shutil.copytree(
            t.path, data / t.name, ignore=shutil.ignore_patterns("sim", "models", "recon", "grids")
        )
        if not sdk.exists():
            shutil.copytree(
                t.path / "models", sdk / "models", ignore=shutil.ignore_patterns("extrinsics")
            )
            shutil.copytree(t.path / "models" / "extrinsics", sdk / "extrinsics")
    return data, sdk


def test_real_layout_runs_through_recon_and_eval(robotcar_shaped, tiny_dataset, tmp_path, capsys):
    data, sdk = robotcar_shaped
    first = sorted(data.iterdir())[0]
    assert cli(["reconstruct", str(first)]) == 2  # no models: a clear error, not a traceback
    assert "needs the SDK's models/ folder" in capsys.readouterr().err

    sim = open_dataset(data, sdk / "models")
    for t in sim:
        assert not t.has_sim
        assert cli(["reconstruct", str(t.path), "--models", str(sdk / "models"), "--quiet"]) == 0
        assert (
            cli(
                [
                    "voxelize",
                    str(t.path),
                    "--models",
                    str(sdk / "models"),
                    "--shape",
                    "16",
                    "16",
                    "8",
                    "--no-preview",
                ]
            )
            == 0
        )
        report = json.loads((t.path / "recon" / "stereo-dso" / "report.json").read_text())
        assert report["frames"] == len(t)
    report_dir = tmp_path / "report"
    config = tmp_path / "eval.toml"  # the tiny route leaves a dozen training frames: small PCA
    config.write_text(
        "train_frames = 40\ndims = [8]\n[densevlad]\nvocabulary = 16\npca_dim = 8\nstep = 8\n"
    )
    assert (
        cli(
            [
                "evaluate",
                "--data",
                str(data),
                "--models",
                str(sdk / "models"),
                "--out",
                str(report_dir),
                "--config",
                str(config),
                "--baselines",
                "densevlad",
                "--max-pairs",
                "1",
            ]
        )
        == 0
    )
    metrics = json.loads((report_dir / "metrics.json").read_text())
    assert_every_pair_scored(metrics, ["DenseVLAD"])
    assert len(metrics["pairs"]) == 1  # --max-pairs
    assert (report_dir / "report.md").read_text().count("DenseVLAD") >= 1
    # the poses read from the SDK-style layout are the simulator's, about another UTM origin
    orig = open_dataset(tiny_dataset)[0]
    np.testing.assert_allclose(sim[0].poses[:, :3, :3], orig.poses[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(
        sim[0].poses[:, :3, 3] + sim[0].origin,
        orig.poses[:, :3, 3] + orig.origin,
        rtol=0,
        atol=1e-6,
    )
