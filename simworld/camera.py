"""The simulated stereo rig: its field of view, baseline, height above the road and depth range,
and the pinhole intrinsics that follow from them. No OpenGL here (the renderer is
`simworld.render`), so the dataset writer can describe the cameras without loading it."""

import math

import numpy as np

HFOV_DEG = 66.0
BASELINE = 0.24  # metres, as RobotCar's Bumblebee XB3 outer pair
CAMERA_HEIGHT = 1.5  # metres above the road, roughly the Bumblebee on RobotCar's roof
ZNEAR, ZFAR = 0.25, 400.0


def intrinsics(width, height, hfov_deg=HFOV_DEG):
    f = width / 2 / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


def T_left_right(baseline=BASELINE):
    """Right camera -> left camera: the right one sits `baseline` along the left camera's x."""
    T = np.eye(4)
    T[0, 3] = baseline
    return T
