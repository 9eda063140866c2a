"""Fuzz of the readers (issue 30, part 4): for each kind of file a stage reads, truncated,
bit-flipped and type-changed copies go through the command that reads it. Each must stop with exit
status 2 and a one-line message naming the file, no traceback and nothing written; or, where the
damage leaves a file that is still valid (a flipped bit in weights, pixels or a number, a CSV cut at
the end of a row), run to a complete output. Which copies may be accepted:

  - bit flips, in any kind: a flip can land where no format has a check (JPEG data, tensor data,
    a digit of a number, a zip member's date);
  - truncations, in text kinds only: a cut at the end of a line leaves a shorter valid file;
  - type changes never: each is a file of the wrong kind, dtype or shape.

Seeded (the same cases every run); the commands run in this process (structvpr.cli.main), on
copies of `small_benchmark`'s files."""

import io
import json
import shutil
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from core.frames import position_distances
from eval.vprbench import write_image_set
from learning import read_descriptors
from recon.cloud import Reconstruction
from recon.grids import GridSet
from simworld.traversal import Traversal
from structvpr.cli import main as cli

SUMMER, NIGHT = "data/2015-06-16-12-30-00", "data/2014-12-10-22-30-00"
GRID = "grids/bo_b40x40x20_s16x16x8_n10_stereo-dso.npz"
FLIPS = 3


@pytest.fixture(scope="module")
def work(small_benchmark, tmp_path_factory):
    """Copies of the benchmark's files to damage: the dataset, the run twice (one to describe with,
    one to evaluate, with its descriptors), an image set in the VPR-Bench layout (night queries
    as jpg, summer references as png, sequence.json) and the summer reconstruction as COLMAP
    models (bin and txt)."""
    root = tmp_path_factory.mktemp("fuzz")
    shutil.copytree(
        small_benchmark / "data", root / "data", ignore=shutil.ignore_patterns("contact_sheet.png")
    )
    run = small_benchmark / "runs" / "appearance-s0"
    shutil.copytree(
        run, root / "run-describe", ignore=shutil.ignore_patterns("last.pt", "tb", "descriptors")
    )
    shutil.copytree(run, root / "run-evaluate", ignore=shutil.ignore_patterns("last.pt", "tb"))
    night, summer = Traversal.open(root / NIGHT), Traversal.open(root / SUMMER)
    (root / "set" / "query").mkdir(parents=True)
    for k, i in enumerate(range(0, len(night), 2)):
        cv2.imwrite(str(root / "set" / "query" / f"image{k:05d}.jpg"), night.image(i)[..., ::-1])
    near = position_distances(night.poses[::2], summer.poses[::2]) < 3.0
    write_image_set(
        root / "set",
        [],
        [summer.image(i) for i in range(0, len(summer), 2)],
        [np.flatnonzero(row) for row in near],
        sequence=True,
    )
    for fmt in ("bin", "txt"):
        assert (
            cli(
                [
                    "export",
                    str(root / SUMMER),
                    "--what",
                    "model",
                    "--format",
                    fmt,
                    "--out",
                    str(root / f"model-{fmt}"),
                    "--quiet",
                ]
            )
            == 0
        )
    (root / "eval.toml").write_text(
        "dims = [8]\ntiming_repeats = 1\nfigure_queries = 0\ntrain_frames = 10\n"
    )
    return root


# -- copies of a file, damaged ---------------------------------------------------------------------


def truncations(data):
    return [(f"cut at {n}", data[:n]) for n in sorted({0, len(data) // 2, len(data) - 1})]


def flips(data, name):
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    out = []
    for _ in range(FLIPS):
        i, bit = int(rng.integers(len(data))), int(rng.integers(8))
        out.append(
            (
                f"bit {bit} of byte {i} flipped",
                data[:i] + bytes([data[i] ^ 1 << bit]) + data[i + 1 :],
            )
        )
    return out


def npz(**arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def pt(obj):
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def image(ext, w, h, dtype=np.uint8):
    return cv2.imencode(ext, np.full((h, w, 3) if dtype == np.uint8 else (h, w), 100, dtype))[
        1
    ].tobytes()


def arrays(data):
    with np.load(io.BytesIO(data)) as f:
        return dict(f)


def replace_field(data, row, column, value):
    """A CSV with one field replaced."""
    lines = data.decode().splitlines()
    cells = lines[row].split(",")
    cells[column] = value
    lines[row] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode()


# -- what a command that accepted a file must have written ----------------------------------------


def printed(*keys):
    return lambda root, out: all(f"{k}:" in out for k in keys)


def grids_of(traversal):
    return lambda root, out: (
        len(GridSet(root / traversal / GRID)) == len(Traversal.open(root / traversal))
    )


def recon_of(traversal, backend):
    return lambda root, out: (
        len(Reconstruction.load(root / traversal / "recon" / backend).timestamps) > 0
    )


def ply(path):
    return lambda root, out: (root / path).read_bytes().find(b"end_header\n") > 0


def descriptors(path):
    return lambda root, out: len(read_descriptors(root / path)[0]) > 0


def report(folder):
    return lambda root, out: (
        "methods" in json.loads((root / folder / "metrics.json").read_text())
        and (root / folder / "report.md").read_text().startswith("#")
    )


# -- the kinds: the file, the command that reads it, what it writes, its type changes -------------

INFO = ["info", SUMMER, "--check-images"]
VOXELIZE = ["voxelize", NIGHT, "--shape", "16", "16", "8", "--overwrite", "--no-preview", "--quiet"]
EXPORT = ["export", SUMMER, "--what", "grids", "--frame", "3", "--out", "out/grid.ply", "--quiet"]
DESCRIBE = ["describe", "--run", "run-describe", SUMMER, "--precision", "fp32"]
EVALUATE = [
    "evaluate",
    "--run",
    "run-evaluate",
    "--data",
    "data",
    "--out",
    "out/report",
    "--config",
    "eval.toml",
    "--baselines",
    "none",
    "--precision",
    "fp32",
]
IMAGES = [
    "evaluate",
    "--images",
    "set",
    "--run",
    "run-evaluate",
    "--out",
    "out/report",
    "--config",
    "eval.toml",
    "--baselines",
    "none",
    "--precision",
    "fp32",
]


def colmap(fmt):
    return [
        "reconstruct",
        SUMMER,
        "--backend",
        "colmap-import",
        "--model",
        f"model-{fmt}",
        "--overwrite",
        "--quiet",
    ]


def a_png(folder):
    """A frame's image, not the first: a real traversal's first one sets the size of the others."""
    return lambda root: sorted((root / folder).iterdir())[3].relative_to(root).as_posix()


KINDS = {  # name: (file, text?, command, complete output, type changes of the original bytes)
    "stereo image": (
        a_png(f"{SUMMER}/stereo/left"),
        False,
        INFO,
        printed("frames", "origin_utm"),
        lambda d: [
            ("a jpg of another size", image(".jpg", 70, 50)),
            ("a png of another size", image(".png", 80, 60)),
            ("a 16-bit png", image(".png", 160, 120, np.uint16)),
            ("text", b"not an image\n"),
        ],
    ),
    "stereo.timestamps": (
        f"{SUMMER}/stereo.timestamps",
        True,
        INFO,
        printed("frames", "origin_utm"),
        lambda d: [
            ("not UTF-8", b"\xff\xfe 1\n"),
            ("a float timestamp", b"1434457800000000.5 1\n"),
            ("a timestamp beyond int64", b"99999999999999999999999 1\n"),
        ],
    ),
    "ins.csv": (
        f"{SUMMER}/gps/ins.csv",
        True,
        INFO,
        printed("frames", "origin_utm"),
        lambda d: [
            ("text in a number column", replace_field(d, 3, 5, "north")),
            ("NaN northing", replace_field(d, 3, 5, "nan")),
            ("a zip archive", npz(a=np.zeros(3))),
        ],
    ),
    "vo.csv": (
        f"{SUMMER}/vo/vo.csv",
        True,
        INFO + ["--poses", "vo"],
        printed("frames", "origin_utm"),
        lambda d: [
            ("text in a number column", replace_field(d, 3, 2, "x")),
            ("a timestamp beyond int64", replace_field(d, 3, 0, "9" * 30)),
        ],
    ),
    "sim/meta.json": (
        f"{SUMMER}/sim/meta.json",
        True,
        INFO,
        printed("frames", "origin_utm"),
        lambda d: [("a list", b"[1, 2]"), ("image_size text", b'{"image_size": "160x120"}')],
    ),
    "points.npz": (
        f"{NIGHT}/recon/stereo-dso/points.npz",
        False,
        VOXELIZE,
        grids_of(NIGHT),
        lambda d: [
            ("text", b"xyz"),
            ("xyz as text", npz(**{**arrays(d), "xyz": arrays(d)["xyz"].astype(str)})),
            ("NaN points", npz(**{**arrays(d), "xyz": arrays(d)["xyz"] * np.nan})),
            (
                "keyframes out of range",
                npz(**{**arrays(d), "keyframe": arrays(d)["keyframe"] + 10**6}),
            ),
            (
                "an object array",
                npz(xyz=np.array([None, 1], object), keyframe=arrays(d)["keyframe"]),
            ),
        ],
    ),
    "poses.npz": (
        f"{NIGHT}/recon/stereo-dso/poses.npz",
        False,
        VOXELIZE,
        grids_of(NIGHT),
        lambda d: [
            ("3x4 poses", npz(**{**arrays(d), "poses": arrays(d)["poses"][:, :3]})),
            ("NaN poses", npz(**{**arrays(d), "poses": arrays(d)["poses"] * np.nan})),
            ("float timestamps", npz(**{**arrays(d), "timestamps": arrays(d)["timestamps"] + 0.5})),
            ("no valid array", npz(**{k: v for k, v in arrays(d).items() if k != "valid"})),
        ],
    ),
    "recon report.json": (
        f"{SUMMER}/recon/stereo-dso/report.json",
        True,
        ["reconstruct", SUMMER, "--quiet"],
        recon_of(SUMMER, "stereo-dso"),
        lambda d: [("a list", b"[1, 2]\n"), ("not UTF-8", b'{"a": "\xff"}')],
    ),
    "grid npz": (
        f"{SUMMER}/{GRID}",
        False,
        EXPORT,
        ply("out/grid.ply"),
        lambda d: [
            ("voxels out of the grid", npz(**{**arrays(d), "index": arrays(d)["index"] + 10**6})),
            ("offsets not ascending", npz(**{**arrays(d), "offsets": arrays(d)["offsets"][::-1]})),
            ("values short", npz(**{**arrays(d), "value": arrays(d)["value"][:3]})),
            ("a spec of no kind", npz(**{**arrays(d), "spec": np.array('{"kind": "zz"}')})),
            ("a spec not JSON", npz(**{**arrays(d), "spec": np.array("bo")})),
            (
                "text timestamps",
                npz(**{**arrays(d), "timestamps": arrays(d)["timestamps"].astype(str)}),
            ),
        ],
    ),
    "model.pt": (
        "run-describe/model.pt",
        False,
        DESCRIBE,
        descriptors(f"run-describe/descriptors/{Path(SUMMER).name}.npz"),
        lambda d: [
            ("text", b"not a checkpoint"),
            ("an empty dict", pt({})),
            ("a list", pt([1, 2])),
            (
                "no model_kwargs",
                pt(
                    {
                        k: v
                        for k, v in torch.load(io.BytesIO(d), weights_only=False).items()
                        if k != "model_kwargs"
                    }
                ),
            ),
            (
                "weights of another shape",
                pt(
                    {
                        **torch.load(io.BytesIO(d), weights_only=False),
                        "model": {
                            k: v[..., :1]
                            for k, v in torch.load(io.BytesIO(d), weights_only=False)[
                                "model"
                            ].items()
                        },
                    }
                ),
            ),
            (
                "NaN weights",
                pt(
                    {
                        **torch.load(io.BytesIO(d), weights_only=False),
                        "model": {
                            k: v * np.nan
                            for k, v in torch.load(io.BytesIO(d), weights_only=False)[
                                "model"
                            ].items()
                        },
                    }
                ),
            ),
        ],
    ),
    "stage best.pt": (
        "run-describe/appearance/best.pt",
        False,
        DESCRIBE + ["--stage", "appearance"],
        descriptors(f"run-describe/descriptors/{Path(SUMMER).name}.appearance.npz"),
        lambda d: [("text", b"not a checkpoint"), ("an int", pt(3))],
    ),
    "run config.toml": (
        "run-evaluate/config.toml",
        True,
        EVALUATE,
        report("out/report"),
        lambda d: [
            ("not UTF-8", b"seed = \xff\n"),
            ("a seed of text", b"seed = 'x'\n"),
            ("an unknown key", b"sede = 0\n"),
        ],
    ),
    "split.json": (
        "run-evaluate/split.json",
        True,
        EVALUATE,
        report("out/report"),
        lambda d: [
            ("a list", b"[1]"),
            ("traversals a list", b'{"traversals": [1]}'),
            ("an entry of text", b'{"traversals": {"a": "b"}}'),
            (
                "timestamps of text",
                json.dumps(
                    {"traversals": {Path(SUMMER).name: {"timestamps": ["x"], "part": ["test"]}}}
                ).encode(),
            ),
        ],
    ),
    "descriptors npz": (
        f"run-evaluate/descriptors/{Path(SUMMER).name}.npz",
        False,
        EVALUATE,
        report("out/report"),
        lambda d: [
            (
                "descriptors of text",
                npz(**{**arrays(d), "descriptors": arrays(d)["descriptors"].astype(str)}),
            ),
            (
                "descriptors 1-D",
                npz(**{**arrays(d), "descriptors": arrays(d)["descriptors"][:, 0]}),
            ),
            (
                "timestamps 2-D",
                npz(**{**arrays(d), "timestamps": arrays(d)["timestamps"][:, None]}),
            ),
            (
                "NaN descriptors",
                npz(**{**arrays(d), "descriptors": arrays(d)["descriptors"] * np.nan}),
            ),
        ],
    ),
    "query jpg": (
        "set/query/image00003.jpg",
        False,
        IMAGES,
        report("out/report"),
        lambda d: [
            ("text", b"not an image"),
            ("an npy array", _npy(np.zeros((30, 40, 3), np.uint8))),
        ],
    ),
    "reference png": (
        "set/ref/image00003.png",
        False,
        IMAGES,
        report("out/report"),
        lambda d: [("text", b"not an image"), ("a zip archive", npz(a=np.zeros(3)))],
    ),
    "ground_truth_new.npy": (
        "set/ground_truth_new.npy",
        False,
        IMAGES,
        report("out/report"),
        lambda d: [
            ("text", b"not an array"),
            ("a zip archive", npz(a=np.zeros(3))),
            ("rows of floats", _npy(np.full((8, 2), 0.5))),
            ("a reference out of range", _npy(np.array([[0, [99]]], dtype=object))),
        ],
    ),
    "sequence.json": (
        "set/sequence.json",
        True,
        IMAGES,
        report("out/report"),
        lambda d: [("a list", b"[true]"), ("not UTF-8", b'{"query": \xff}')],
    ),
    **{
        f"COLMAP {name}": (
            f"model-bin/{name}",
            False,
            colmap("bin"),
            recon_of(SUMMER, "colmap-import"),
            lambda d: [("text", b"# a text model\n"), ("eight zero bytes more", d + bytes(8))],
        )
        for name in ("cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin")
    },
    **{
        f"COLMAP {name}": (
            f"model-txt/{name}",
            True,
            colmap("txt"),
            recon_of(SUMMER, "colmap-import"),
            lambda d: [("binary", bytes(range(256)))],
        )
        for name in ("cameras.txt", "images.txt", "points3D.txt")
    },
}


def _npy(a):
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=a.dtype == object)
    return buf.getvalue()


def _state(root):
    """{file: (size, modification time)} of everything under root: what a command wrote, but
    the logs (log.txt, core.log.log_to), which record a refused run too."""
    return {
        p: (p.stat().st_size, p.stat().st_mtime_ns)
        for p in root.rglob("*")
        if p.is_file() and p.name != "log.txt"
    }


@pytest.mark.parametrize("kind", KINDS)
def test_damaged_file_is_refused_naming_it(kind, work, monkeypatch, capsys):
    where, text, argv, complete, type_changes = KINDS[kind]
    monkeypatch.chdir(work)
    rel = where(work) if callable(where) else where
    path = work / rel
    original = path.read_bytes()
    cases = (
        [("cut", *c) for c in truncations(original)]
        + [("flip", *c) for c in flips(original, kind)]
        + [("type", *c) for c in type_changes(original)]
    )
    accepted = []
    try:
        for group, label, data in cases:
            shutil.rmtree(work / "out", ignore_errors=True)
            path.write_bytes(data)
            before = _state(work)
            capsys.readouterr()
            rc = cli(argv)
            out, err = capsys.readouterr()
            case = f"{kind} {rel} ({label}): exit {rc}\n{err[-2000:]}"
            assert "Traceback" not in err and not list(work.rglob(".*.tmp*")), case
            if rc == 0:
                assert group == "flip" or (group == "cut" and text), f"accepted: {case}"
                assert complete(work, out), f"accepted with an incomplete output: {case}"
                accepted.append(label)
            else:
                last = err.strip().splitlines()[-1]
                assert (
                    rc == 2
                    and last.startswith(f"structvpr {argv[0]}: error: ")
                    and path.name in last
                ), case
                changed = [p for p, h in _state(work).items() if before.get(p) != h]
                assert not changed, f"wrote {changed}: {case}"
    finally:
        path.write_bytes(original)
    print(
        f"fuzz {kind}: {len(cases)} cases, {len(accepted)} accepted as valid "
        f"({'; '.join(accepted) or '-'})"
    )
