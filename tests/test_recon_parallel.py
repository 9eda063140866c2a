"""Several traversals reconstructed and voxelized in parallel processes give the same files, byte
for byte, as one after another; a failing traversal does not stop the others."""

import json
import shutil

import numpy as np

from core.files import write_npz
from structvpr.cli import main as cli


def _copy(tiny_dataset, dest):
    shutil.copytree(tiny_dataset, dest)
    return sorted(p for p in dest.iterdir() if (p / "stereo.timestamps").is_file())


def _files(travs):
    out = {}
    for t in travs:
        for p in sorted((t / "recon").rglob("*.npz")) + sorted((t / "grids").glob("*.npz")):
            out[str(p.relative_to(t.parent))] = p.read_bytes()
        report = json.loads((t / "recon" / "stereo-dso" / "report.json").read_text())
        for timing in ("seconds", "frames_per_second", "traversal"):
            report.pop(timing)
        out[f"{t.name}/report"] = report
    return out


def test_parallel_equals_sequential_byte_for_byte(tiny_dataset, tmp_path):
    seq = _copy(tiny_dataset, tmp_path / "seq")
    par = _copy(tiny_dataset, tmp_path / "par")
    common = ["--frames", "12", "--quiet"]
    grid = ["--shape", "16", "16", "8", "--no-preview", "--quiet"]
    for t in seq:  # the plain way: one traversal per command, in this process
        assert cli(["reconstruct", str(t), *common]) == 0
        assert cli(["voxelize", str(t), *grid]) == 0
    assert (
        cli(["reconstruct", str(tmp_path / "par"), "--workers", "2", *common]) == 0
    )  # a dataset folder
    assert cli(["voxelize", *map(str, par), "--workers", "2", *grid]) == 0
    a, b = _files(seq), _files(par)
    assert len(a) == len(b) == 3 * 4  # points, poses, grids, report per traversal
    assert a.keys() == b.keys()  # keys relative to the dataset folder: the same names
    recon = {
        f"{t.name}/{f}"
        for t in seq
        for f in ("recon/stereo-dso/points.npz", "recon/stereo-dso/poses.npz", "report")
    }
    grids = a.keys() - recon  # and the one grid file each, of the asked-for shape
    assert recon <= a.keys() and sorted(k.split("/grids/bo_")[0] for k in grids) == [
        t.name for t in seq
    ]
    assert all("_s16x16x8_" in k for k in grids)
    for key in a:
        assert a[key] == b[key], key


def test_npz_bytes_do_not_depend_on_the_time(tmp_path, monkeypatch):
    import time

    write_npz(tmp_path / "a.npz", x=np.arange(5))
    monkeypatch.setattr(
        time, "localtime", lambda *a: time.struct_time((2031, 5, 6, 7, 8, 9, 0, 1, 0))
    )
    write_npz(tmp_path / "b.npz", x=np.arange(5))
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    with np.load(tmp_path / "b.npz") as f:
        np.testing.assert_array_equal(f["x"], np.arange(5))


def test_a_failing_traversal_leaves_the_others_done(tiny_dataset, tmp_path, capsys):
    travs = _copy(tiny_dataset, tmp_path / "d")
    bad = travs[1] / "stereo" / "left"
    for p in sorted(bad.iterdir())[3:5]:
        p.write_bytes(b"not a png")
    assert cli(["reconstruct", *map(str, travs), "--workers", "2", "--frames", "8", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "error" in err
    for t in (travs[0], travs[2]):
        assert (t / "recon" / "stereo-dso" / "report.json").is_file()
    assert not (travs[1] / "recon" / "stereo-dso" / "report.json").exists()
