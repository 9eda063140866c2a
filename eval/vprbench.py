"""Image sets in the VPR-Bench layout (Zaffar et al., IJCV 2021): the format most public
place-recognition test sets are distributed in (Nordland, GardensPoint, Corridor, Pittsburgh,
Tokyo 24/7, ...).

    DATASET/query/*              query images (jpg or png, any size, colour or grey)
    DATASET/ref/*                reference (database) images
    DATASET/ground_truth_new.npy object array of rows [query_index, [reference indices]]
    DATASET/sequence.json        optional: {"query": true|false, "ref": true|false}, whether each
                                 set is a sequence (images in drive order along one route)

Files are taken in name order, which is their index order (numbers in names compared as
numbers: 2.jpg before 10.jpg). A row whose list is empty or [-1]
(or a query without a row) has no true match: it is left out of Recall@N but counts in the
precision-recall curve (VPR-Bench's convention).

    s = eval.vprbench.open_image_set("DATASET")
    s.query_image(0), s.ref_image(3)    # H x W x 3 uint8 RGB (grey repeated to three channels)
    s.positives                         # (queries x references) bool: the ground truth
    s.sequence                          # sequence.json's content, None without one
    eval.vprbench.write_image_set(root, queries, refs, ground_truth, sequence=None)   # written
    eval.vprbench.known_set("ESSEX3IN1_dataset")   # ("ESSEX3IN1", False): the table below

The ground truth is a pickled object array, and a downloaded set is a file from elsewhere: it
is unpickled by _GroundTruthUnpickler, which builds numpy arrays, dtypes and scalars and
nothing else (os.system, builtins.eval ... are refused, with exit 2 naming the file).
"""

import codecs
import json
import pickle
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from core.errors import DataError
from core.files import write_text

EXTENSIONS = (".jpg", ".jpeg", ".png")
GROUND_TRUTH = "ground_truth_new.npy"
SEQUENCE_FILE = "sequence.json"

# VPR-Bench sets whose order is known: key (the folder name's letters and digits, lower case, as
# a prefix: "nordland_spring_winter_64x32" is Nordland) -> (name, query and reference sets are
# sequences). Only sets whose recording is certain; others go to the content test.
KNOWN_SETS = {
    "gardenspoint": ("GardensPoint", True),  # one campus walk, day and night, frame for frame
    "nordland": ("Nordland", True),  # a train journey in each season, frame for frame
    "corridor": ("Corridor", True),  # a robot's drives along an indoor corridor
    "livingroom": ("Living room", True),  # a robot's drives round a living room
    "essex3in1": ("ESSEX3IN1", False),  # one image pair per confusing place
    "spedtest": ("SPEDTest", False),  # one image pair per webcam
    "tokyo247": ("Tokyo 24/7", False),  # phone photos of city places
    "pittsburgh": ("Pittsburgh", False),  # street-view cut-outs grouped by place
    "inriaholidays": ("INRIA Holidays", False),  # holiday photos
}


@dataclass
class ImageSet:
    root: Path
    query_paths: list[Path]
    ref_paths: list[Path]
    positives: np.ndarray  # (Q x R) bool
    rows: int  # ground-truth rows in the file
    sequence: dict | None = None  # sequence.json: {"query": bool, "ref": bool}

    @property
    def name(self):
        return self.root.name

    @property
    def has_match(self):
        """(Q,) bool: queries with at least one true reference."""
        return self.positives.any(1)

    def query_image(self, i):
        return read_image(self.query_paths[i])

    def ref_image(self, i):
        return read_image(self.ref_paths[i])

    def images(self, which, indices=None):
        """Iterator over the images of "query" or "ref" (all, or those at `indices`)."""
        paths = self.query_paths if which == "query" else self.ref_paths
        for i in range(len(paths)) if indices is None else indices:
            yield read_image(paths[int(i)])


def read_image(path):
    """H x W x 3 uint8 RGB of a jpg / png file (grey repeated to three channels, alpha dropped,
    16-bit scaled to 8); DataError for a file that cannot be decoded."""
    data = np.fromfile(str(path), np.uint8) if Path(path).is_file() else None
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data is not None and data.size else None
    if img is None:
        raise DataError(path, "unreadable image (not a decodable jpg or png)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def name_order(path):
    """Sort key: the file name with its numbers compared as numbers (image2.jpg before
    image10.jpg; zero-padded names keep their plain order)."""
    return [
        (0, int(part), part) if part.isdigit() else (1, 0, part)
        for part in re.split(r"(\d+)", Path(path).name)
        if part
    ]


def _listing(folder):
    if not folder.is_dir():
        raise DataError(
            folder, f"missing folder: a VPR-Bench dataset has {folder.name}/ with its images"
        )
    files = sorted(
        (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in EXTENSIONS),
        key=name_order,
    )
    if not files:
        raise DataError(folder, f"no {'/'.join(e[1:] for e in EXTENSIONS)} images")
    return files


class _Refused(pickle.UnpicklingError):
    """A global that no ground truth needs."""


def _latin1(text, encoding):
    # protocol 2 pickles carry bytes (an array's data) as _codecs.encode(text, "latin1")
    if encoding not in ("latin1", "latin-1"):
        raise _Refused(f"_codecs.encode(..., {encoding!r})")
    return codecs.encode(text, "latin1")


def _no_bytes(*args):
    # and empty bytes (an empty array's data) as bytes()
    if args:
        raise _Refused("bytes(...)")
    return b""


# numpy's own pickling functions (wherever this numpy keeps them), under the module names that
# numpy 1 and Python 2's numpy (numpy.core) and numpy 2 (numpy._core) write
_RECONSTRUCT, _SCALAR = np.empty(0).__reduce__()[0], np.int64(0).__reduce__()[0]
_GROUND_TRUTH_GLOBALS = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("_codecs", "encode"): _latin1,
    ("__builtin__", "bytes"): _no_bytes,
    ("builtins", "bytes"): _no_bytes,
    **{
        (m, f): fn
        for m in ("numpy.core.multiarray", "numpy._core.multiarray")
        for f, fn in (("_reconstruct", _RECONSTRUCT), ("scalar", _SCALAR))
    },
}


class _GroundTruthUnpickler(pickle.Unpickler):
    """Numpy object arrays of ints, lists, tuples and int arrays (what VPR-Bench ground truths
    hold: np.int64 scalars, python ints, lists, numpy arrays); any other global is refused."""

    def find_class(self, module, name):
        if (module, name) not in _GROUND_TRUTH_GLOBALS:
            raise _Refused(f"{module}.{name}")
        return _GROUND_TRUTH_GLOBALS[module, name]


def _read_npy(path):
    """The array in a .npy file; an object array through _GroundTruthUnpickler."""
    fmt = np.lib.format
    with open(path, "rb") as f:
        header = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(
            fmt.read_magic(f)
        )
        if header is None or not header(f)[2].hasobject:  # version 3: only for unicode field names
            f.seek(0)
            return np.load(f, allow_pickle=False)
        # latin1: how a Python 2 pickle's array data must decode (no effect on Python 3 pickles)
        return _GroundTruthUnpickler(f, encoding="latin1").load()


def _ground_truth(path, n_query, n_ref):
    if not path.is_file():
        raise DataError(path, "missing ground truth (rows [query_index, [reference indices]])")
    try:
        gt = _read_npy(path)
    except _Refused as e:
        raise DataError(
            path,
            f"holds a pickled {e}, which no ground truth needs (rows of ints and lists "
            f"or arrays of ints): refused, as reading it could run code",
        ) from None
    except Exception as e:  # numpy and pickle raise several kinds for a damaged file
        raise DataError(path, f"unreadable ground truth: {e}") from None
    positives = np.zeros((n_query, n_ref), bool)
    seen = set()
    for k, row in enumerate(gt):
        try:
            q, refs = row[0], row[1]
            q = int(q)
            refs = np.atleast_1d(np.asarray(refs, dtype=np.int64)).ravel()
        except (TypeError, ValueError, IndexError):
            raise DataError(
                path, f"row {k} is not [query_index, [reference indices]]: {row!r}"
            ) from None
        if not 0 <= q < n_query:
            raise DataError(
                path,
                f"row {k} names query {q}, but query/ has {n_query} images "
                f"(indices 0..{n_query - 1})",
            )
        if q in seen:
            raise DataError(path, f"row {k}: query {q} has a second row")
        seen.add(q)
        if refs.size == 1 and refs[0] == -1:
            continue  # VPR-Bench's "no true match"
        bad = refs[(refs < 0) | (refs >= n_ref)]
        if bad.size:
            raise DataError(
                path,
                f"row {k} (query {q}) names reference {int(bad[0])}, but ref/ has "
                f"{n_ref} images (indices 0..{n_ref - 1})",
            )
        positives[q, refs] = True
    return positives, len(gt)


def read_sequence_file(path):
    """{"query": bool, "ref": bool} of a sequence.json, None where there is none."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(path, f"unreadable: {e}") from None
    if not (
        isinstance(data, dict)
        and set(data) == {"query", "ref"}
        and all(isinstance(v, bool) for v in data.values())
    ):
        raise DataError(
            path,
            'expected {"query": true|false, "ref": true|false} (whether each set '
            f"is a sequence: images in drive order along one route), got {data!r:.80}",
        )
    return data


def known_set(name):
    """(name, sequences?) of a VPR-Bench set in KNOWN_SETS by its folder name, else None."""
    key = re.sub(r"[^a-z0-9]", "", name.lower())
    return next((v for k, v in KNOWN_SETS.items() if key.startswith(k)), None)


def open_image_set(root):
    """The ImageSet at `root` (checked: folders, ground truth indices; images are read lazily,
    each one checked when it is read)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(root, "image set folder not found")
    queries, refs = _listing(root / "query"), _listing(root / "ref")
    positives, rows = _ground_truth(root / GROUND_TRUTH, len(queries), len(refs))
    return ImageSet(root, queries, refs, positives, rows, read_sequence_file(root / SEQUENCE_FILE))


def write_image_set(root, queries, refs, ground_truth, ext="png", sequence=None):
    """Writes RGB (or grey) uint8 images and the ground truth (per query: a list of reference
    indices, empty for none) in the VPR-Bench layout, and sequence.json where `sequence` is given
    (a bool for both sets, or {"query": bool, "ref": bool}); returns open_image_set(root)."""
    root = Path(root)
    if sequence is not None:
        root.mkdir(parents=True, exist_ok=True)
        both = {"query": sequence, "ref": sequence} if isinstance(sequence, bool) else sequence
        write_text(root / SEQUENCE_FILE, json.dumps(both) + "\n")
    for name, images in (("query", queries), ("ref", refs)):
        (root / name).mkdir(parents=True, exist_ok=True)
        for i, im in enumerate(images):
            im = np.asarray(im)
            im = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_RGB2BGR)
            if not cv2.imwrite(str(root / name / f"image{i:05d}.{ext}"), im):
                raise DataError(root / name, f"could not write image {i}")
    gt = np.empty((len(ground_truth), 2), dtype=object)
    for q, r in enumerate(ground_truth):
        gt[q, 0], gt[q, 1] = q, [int(x) for x in r]
    np.save(root / GROUND_TRUTH, gt, allow_pickle=True)
    return open_image_set(root)
