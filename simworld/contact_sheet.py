"""The contact sheet of a dataset: a PNG grid with a row per traversal and a column per place,
so that a person sees the same places under every condition at a glance."""

from pathlib import Path

import cv2
import numpy as np

from core.errors import WriteError
from core.files import atomic_path

from .traversal import Traversal

LABEL_WIDTH = 200  # pixels of the column that names each row's traversal and condition


def contact_sheet(out, names, places=6, thumb_width=240):
    """<out>/contact_sheet.png: a row per traversal of `names`, a column per place (the frames
    nearest to evenly spaced positions of the first traversal). Returns its path."""
    trs = [Traversal.open(Path(out) / n) for n in names]
    ref = trs[0].poses[:, :3, 3]
    picks = np.linspace(0, len(ref) - 1, min(places, len(ref))).round().astype(int)
    W, H = trs[0].image_size
    th = int(thumb_width * H / W)
    rows = []
    for t in trs:
        P = t.poses[:, :3, 3]
        cells = []
        for p in picks:
            i = int(np.argmin(np.linalg.norm(P - ref[p], axis=1)))
            cells.append(cv2.resize(t.image(i), (thumb_width, th), interpolation=cv2.INTER_AREA))
        rows.append(np.concatenate([_label(t, th)] + cells, 1))
    sheet = np.concatenate(rows, 0)
    path = Path(out) / "contact_sheet.png"
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):  # it raises nothing
            raise WriteError(
                path, "the PNG encoder could not write it (disk full or a file-size limit?)"
            )
    return path


def _label(t, height):
    """The row's label: the traversal's name, and its condition below in dark red."""
    label = np.full((height, LABEL_WIDTH, 3), 255, np.uint8)
    cond = t.sim_meta.get("condition", {}).get("name", "") if t.has_sim else ""
    font, line = cv2.FONT_HERSHEY_SIMPLEX, cv2.LINE_AA
    cv2.putText(label, t.name, (6, height // 2 - 8), font, 0.45, (0, 0, 0), 1, line)
    cv2.putText(label, cond, (6, height // 2 + 14), font, 0.5, (0, 0, 160), 1, line)
    return label
