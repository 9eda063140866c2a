"""The settings of stereo-dso (recon.stereo_dso): one short line each on what a field is and why
it has its value. How the values were measured and chosen: BENCHMARKS.md, "stereo-dso: how its
settings were chosen"."""

import dataclasses

from core.config import choice, ranged
from simworld.traversal import DEMOSAIC


@dataclasses.dataclass
class StereoDSOConfig:
    # pyramid levels of coarse-to-fine tracking; the coarsest only in turns and for a second try
    # at a lost frame: it widens the basin for fast turns but pulls dark frames off the straight
    levels: int = ranged(4, 1, 6)
    coarsest_turn: float = ranged(2.0, 0.0, 180.0)  # degrees a frame that count as a turn
    iterations: int = ranged(10, 1, 1000)  # Gauss-Newton iterations per level at most
    window: int = ranged(5, 1, 100)  # keyframes whose points the tracker aligns against
    keyframe_distance: float = ranged(1.0, 0.0, 1000.0)  # metres moved since the last keyframe
    keyframe_angle: float = ranged(5.0, 0.0, 180.0)  # degrees turned since the last keyframe
    # ... or fewer than this fraction of the window's points in view
    keyframe_visible: float = ranged(0.5, 0.0, 1.0)
    # below this a keyframe cannot be made, or tracking is lost
    min_points: int = ranged(100, 1, 10**6)
    max_points: int = ranged(3000, 1, 10**6)  # tracking points drawn from the window
    # metres; farther stereo points are dropped: far points fix the heading
    max_depth: float = ranged(80.0, 0.0, 1e4, open_lo=True)
    # metres; sets the stereo disparity range (and its cost)
    min_depth: float = ranged(2.0, 0.5, 1000.0)
    # grey levels (of the contrast-normalised images when contrast_sigma > 0)
    huber: float = ranged(8.0, 0.0, 1000.0, open_lo=True)
    # pull of (a, b) to the previous frame's, relative to the data
    affine_prior: float = ranged(100.0, 0.0, 1e6)
    # grey levels of inlier residual at full resolution
    max_rmse: float = ranged(20.0, 0.0, 1000.0, open_lo=True)
    # fraction of visible points with a residual under 2 huber
    min_inliers: float = ranged(0.4, 0.0, 1.0)
    # metres of disagreement with the motion prediction
    max_jump: float = ranged(3.0, 0.0, 1e4, open_lo=True)
    # a later motion hypothesis wins only below this times the cost of the first: headlights and
    # rain otherwise favour standing still
    hypothesis_margin: float = ranged(0.9, 0.0, 10.0, open_lo=True)
    # tracking is also lost when its motion since the last keyframe disagrees with the traversal's
    # own (INS/odometry, as an IMU-aided VO checks) by more than this many metres plus
    # `check_fraction` of the distance; 0 turns the check off
    check_distance: float = ranged(0.3, 0.0, 1000.0)
    check_fraction: float = ranged(0.2, 0.0, 10.0)
    # ... or its rotation by more than this many degrees (a gyro's check)
    check_angle: float = ranged(1.5, 0.0, 180.0)
    # pixel selection: one per cell x cell square (0: 6 px at 640 wide)
    cell: int = ranged(0, 0, 256)
    # grey levels above the block median gradient (DSO: 7); lower takes more points in dark images
    gradient_threshold: float = ranged(5.0, 0.0, 255.0)
    # Levenberg-Marquardt iterations of the joint adjustment of the window's keyframe poses and
    # depths after each new keyframe (recon.window_ba; 0: none): less drift for some frame rate
    window_iterations: int = ranged(4, 0, 1000)
    # ... on this many of the finest pyramid levels, coarse to fine
    window_levels: int = ranged(1, 1, 6)
    window_points: int = ranged(1500, 1, 10**6)  # ... with at most this many of the window's points
    refine_depth: bool = True  # temporal-stereo depth refinement of keyframe points
    # ... once this many later frames are tracked (or on retiring)
    refine_frames: int = ranged(8, 1, 1000)
    # each stereo point's disparity accuracy (the depth prior of tracking and refinement):
    # photometric_sigma over the root of its patch's squared x gradients, and this many pixels
    # added in quadrature for what image noise does not explain
    stereo_sigma_px: float = ranged(0.3, 0.0, 100.0)
    joint_depth: bool = True  # False: tracking holds the depths fixed (as exact)
    # grey levels of photometric noise per pattern pixel
    photometric_sigma: float = ranged(4.0, 0.0, 255.0, open_lo=True)
    # refined points with a larger photometric error are dropped
    max_point_rmse: float = ranged(10.0, 0.0, 1000.0, open_lo=True)
    # tracking aligns local-contrast-normalised images: at every pyramid level each pixel's
    # difference from its Gaussian neighbourhood (sigma in that level's pixels) over the
    # neighbourhood's standard deviation plus `contrast_floor` grey levels, times `contrast_scale`:
    # smooth illumination that moves with the car (headlights, lamp glow, vignetting) and local gain
    # drop out, and dark images get the contrast of bright ones. 0 aligns raw grey levels.
    contrast_sigma: float = ranged(2.0, 0.0, 100.0)
    contrast_floor: float = ranged(4.0, 0.0, 255.0, open_lo=True)
    contrast_scale: float = ranged(32.0, 0.0, 1000.0, open_lo=True)
    # rain streaks (bright, one or two pixels wide, vertical, new in every frame) are removed by a
    # horizontal grey opening of this many pixels (1: never), before anything else sees the
    # images; an opening, not a median, because it keeps dark thin lines
    streak_width: int = ranged(3, 1, 63)
    # ... in frames where more than this fraction of the left image's pixels lie on thin lines
    # (more than 8 grey levels off the horizontal median of that width, three pixels in a column):
    # above what sun, night and snow reach, below rain
    streak_fraction: float = ranged(0.012, 0.0, 1.0)
    # stereo points whose 5x5 left and right patches at the found disparity correlate worse than
    # this (1 - ZNCC) are dropped: mismatches, occlusions, matches pulled by rain streaks (2: off)
    max_stereo_dissimilarity: float = ranged(0.05, 0.0, 2.0)
    # how stereo matching demosaics the Bayer images (simworld.traversal.DEMOSAIC): bilinear
    # biases the disparities; tracking and the window adjustment keep bilinear, whose images
    # give the adjustment a wider basin
    stereo_demosaic: str = choice("vng", *DEMOSAIC)
