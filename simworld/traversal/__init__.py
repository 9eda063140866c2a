"""One drive ("traversal") on disk in the Oxford RobotCar layout: the writer the simulator uses
and the reader every later stage uses, for synthetic and real RobotCar traversals alike.

    t = Traversal.open("dataset/2014-12-09-13-21-02", models="robotcar-sdk/models")
    t.timestamps, t.poses            # int64 us; N x 4 x 4 left camera (OpenCV) -> world (NED m)
    t.image(0, "left")               # H x W x 3 uint8 RGB, demosaiced (and undistorted for real)

    w = TraversalWriter("dataset/2020-06-21-12-00-00", K=K, image_size=(640, 480), origin=...)
    w.append(timestamp_us, pose, left_rgb, right_rgb, depth=(dl, dr))
    t = w.close()

Layout (DESIGN.md "The traversal on disk"): stereo.timestamps, stereo/{left,right}/<us>.png
(Bayer GBRG), gps/ins.csv, vo/vo.csv, tags.yaml, models/ (SDK text format, with
models/extrinsics/), sim/ (meta.json, depth/{left,right}/<us>.png in uint16 millimetres,
masks/<name>/{left,right}/<us>.png). Importing this package does not import the simulator.

The names below are the package's public interface (every later layer imports them from here);
the parts: `reader` (Traversal, open_dataset), `writer` (TraversalWriter), `journal` (the
journal of a traversal being written), `images` (Bayer mosaic, PNG files), `index`
(stereo.timestamps, tags, sim meta), `poses` (INS, RTK and VO files), `sdk` (the RobotCar SDK's
camera models, extrinsics and CSV formats).
"""

from .images import DEMOSAIC, demosaic_gbrg, mosaic_gbrg
from .journal import JOURNAL, read_journal
from .reader import Frame, Traversal, open_dataset
from .writer import TraversalWriter

__all__ = [
    "DEMOSAIC",
    "JOURNAL",
    "Frame",
    "Traversal",
    "TraversalWriter",
    "demosaic_gbrg",
    "mosaic_gbrg",
    "open_dataset",
    "read_journal",
]
