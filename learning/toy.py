"""A toy place dataset in memory, for tests and benchmarks: traversals drive one straight road;
the image is a window onto a long random texture strip (so nearby places look alike) under a
per-traversal appearance change, the grid a window onto a sparse random occupancy strip (the
structure does not change with appearance)."""

import numpy as np

from core import frames

from .data import MemorySamples


def toy_samples(
    traversals=3,
    length_m=60,
    spacing_m=1.0,
    image_size=(32, 24),
    grid_shape=(16, 16, 8),
    px_per_m=2,
    occupancy=0.05,
    appearance_change=0.3,
    seed=0,
):
    rng = np.random.default_rng(seed)
    w, h = image_size
    x_len = int(length_m * px_per_m) + w + 1
    strip = rng.random((3, h, x_len)).astype(np.float32)
    strip = (strip + np.roll(strip, 1, 2) + np.roll(strip, -1, 2)) / 3  # a little smoother
    gx, gy, gz = grid_shape
    occ = (rng.random((int(length_m * px_per_m) + gx + 1, gy, gz)) < occupancy).astype(np.float32)
    xs = np.arange(0, length_m, spacing_m)
    poses, groups, images, grids = [], [], [], []
    for t in range(traversals):
        gain = 1 + appearance_change * rng.uniform(-1, 1, (3, 1, 1))
        bias = appearance_change * rng.uniform(-0.5, 0.5, (3, 1, 1))
        for x in xs + rng.uniform(-0.3, 0.3, len(xs)):
            o = int(round(max(x, 0) * px_per_m))
            img = strip[:, :, o : o + w] * gain + bias + 0.05 * rng.standard_normal((3, h, w))
            images.append(np.clip(img, 0, 1).astype(np.float32) - 0.5)
            grids.append(occ[o : o + gx])
            # the vehicle drives north (its x axis) 1.5 m above the ground; the camera looks ahead
            poses.append(
                frames.build_se3((x, rng.normal(0, 0.2), -1.5, 0, 0, 0)) @ frames.T_VEHICLE_CAMERA
            )
            groups.append(t)
    return MemorySamples(np.stack(poses), np.array(groups), np.stack(images), np.stack(grids))
