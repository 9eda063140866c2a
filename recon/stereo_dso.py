"""`stereo-dso`: semi-dense stereo visual odometry in the spirit of stereo DSO (Engel et al.; Wang
et al.), in numpy/OpenCV.

- Images: in frames with rain streaks (thin bright vertical lines, new in every frame) a
  horizontal grey opening removes them before anything else sees the images.
- Keyframes: pixels selected on image gradients (edges included), depth from the stereo pair
  (SGBM + sub-pixel refinement; points whose left and right patches correlate poorly are
  dropped), then refined by temporal stereo against the frames tracked while the keyframe is in
  the window (recon.depth_refine).
- Tracking: direct photometric alignment, coarse to fine over an image pyramid, of the current
  frame against the points of a sliding window of keyframes, with an affine brightness model and
  Huber weights (Levenberg-Marquardt on SE(3) x (a, b)). Each point's inverse depth is a
  parameter of the alignment too, held to its keyframe's estimate within that point's accuracy
  (from the stereo fit, or the temporal refinement's posterior) and eliminated by a Schur
  complement: with the depths taken as exact, their noise shortens every estimated step (errors
  in variables; 4-9 % of the distance at night at 320x240, where far points have 2-3 px of
  disparity and dark patches give it to 0.3 px). Two motion hypotheses (constant
  velocity and none) are aligned on the coarse levels and the better one (the no-motion one only
  when clearly better) refined. Every pyramid level is local-contrast normalised first, so that
  light that moves with the car (headlights, lamp glow) and dark, low-contrast images do not
  pull the alignment towards standing still.
- A new keyframe when the camera moved or turned enough since the last one, or too few window
  points remain in view. After each, the poses of the window's keyframes and their points'
  depths are adjusted jointly against every keyframe of the window (recon.window_ba, DSO's
  windowed bundle adjustment without marginalisation).
- Tracking loss (too few inliers, too large residuals, an implausible jump, or a motion that
  disagrees grossly with the traversal's INS/odometry, as an IMU-aided VO checks) and frames where no
  keyframe can be made (black or textureless images) are detected, warned about by frame, and
  recorded in the report; tracking re-initialises from stereo at the next usable frame, placed by
  the traversal's own relative motion (INS/odometry) since the last tracked frame.

The trajectory starts at the traversal's first pose, so points are in (drifting) world metres.
"""

import dataclasses
import json
import warnings

import cv2
import numpy as np

from core.config import choice, ranged, validate
from core.frames import exp_se3, invert_se3, make_rigid, rotation_angle_deg
from simworld.traversal import DEMOSAIC

from .cloud import Reconstruction
from .depth_refine import inverse_depth_prior, refine_keyframe
from .pixels import (
    backproject,
    gradient_magnitude,
    grey,
    index_intrinsics,
    pyramid,
    sample,
    select_pixels,
)
from .stereo import PATCH, depth_at
from .window_ba import adjust_window


@dataclasses.dataclass
class StereoDSOConfig:
    # pyramid levels for coarse-to-fine tracking; the coarsest (40x30 at 320x240) only in turns
    # (a predicted rotation of `coarsest_turn` degrees a frame or more) and for a second try at a
    # frame the others lost: it widens the basin for turns of 4-6 degrees a frame, but pulls dark
    # frames off on the straight (night drift 3.1 against 2.5 % with it always on)
    levels: int = ranged(4, 1, 6)
    coarsest_turn: float = ranged(2.0, 0.0, 180.0)
    iterations: int = ranged(10, 1, 1000)  # Gauss-Newton iterations per level at most
    window: int = ranged(5, 1, 100)  # keyframes whose points the tracker aligns against
    keyframe_distance: float = ranged(1.0, 0.0, 1000.0)  # metres moved since the last keyframe
    keyframe_angle: float = ranged(5.0, 0.0, 180.0)  # degrees turned since the last keyframe
    keyframe_visible: float = ranged(
        0.5, 0.0, 1.0
    )  # or fewer than this fraction of window points in view
    min_points: int = ranged(
        100, 1, 10**6
    )  # below this a keyframe cannot be made / tracking is lost
    max_points: int = ranged(3000, 1, 10**6)  # tracking points drawn from the window
    # metres; farther stereo points are dropped. Points 40-80 m away fix the heading (the drift
    # over 100 m at night); the grids' box ends nearer than that
    max_depth: float = ranged(80.0, 0.0, 1e4, open_lo=True)
    min_depth: float = ranged(
        2.0, 0.5, 1000.0
    )  # metres; sets the stereo disparity range (and its cost)
    # grey levels (of the contrast-normalised images when contrast_sigma > 0)
    huber: float = ranged(8.0, 0.0, 1000.0, open_lo=True)
    # pull of (a, b) to the previous frame's, relative to the data
    affine_prior: float = ranged(100.0, 0.0, 1e6)
    # grey levels of inlier residual at full resolution
    max_rmse: float = ranged(20.0, 0.0, 1000.0, open_lo=True)
    min_inliers: float = ranged(
        0.4, 0.0, 1.0
    )  # fraction of visible points with residual under 2 huber
    max_jump: float = ranged(
        3.0, 0.0, 1e4, open_lo=True
    )  # metres of disagreement with the motion prediction
    # a later motion hypothesis wins only below this times the cost of the first
    hypothesis_margin: float = ranged(0.9, 0.0, 10.0, open_lo=True)
    # tracking is also lost when its motion since the last keyframe disagrees with the traversal's
    # own relative motion (INS/odometry, as an IMU-aided VO checks) by more than this many metres
    # plus `check_fraction` of the distance; 0 turns the check off
    check_distance: float = ranged(0.3, 0.0, 1000.0)
    check_fraction: float = ranged(0.2, 0.0, 10.0)
    # ... or its rotation by more than this many degrees (a gyro's check)
    check_angle: float = ranged(1.5, 0.0, 180.0)
    cell: int = ranged(
        0, 0, 256
    )  # pixel selection: one per cell x cell square (0: 6 px at 640 wide)
    # grey levels above the block median gradient (DSO: 7); 5 takes more points in dark images,
    # where few pass 7, for about a tenth of the frame rate
    gradient_threshold: float = ranged(5.0, 0.0, 255.0)
    # Levenberg-Marquardt iterations of the joint adjustment of the window's keyframe poses and
    # depths after each new keyframe (recon.window_ba; 0: none): on 400 m drives it cuts the ATE
    # by a third to a half by day and at night, and costs 10-30 % of the frame rate
    window_iterations: int = ranged(4, 0, 1000)
    window_levels: int = ranged(
        1, 1, 6
    )  # ... on this many of the finest pyramid levels, coarse to fine
    window_points: int = ranged(1500, 1, 10**6)  # ... with at most this many of the window's points
    refine_depth: bool = True  # temporal-stereo depth refinement of keyframe points
    refine_frames: int = ranged(
        8, 1, 1000
    )  # ... once this many later frames are tracked (or on retiring)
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
    # rain streaks (bright, one or two pixels wide, vertical, different in every frame) are removed
    # by a horizontal grey opening (minimum, then maximum) of this many pixels before anything else
    # sees the images (1: never), in frames where more than `streak_fraction` of the left image's
    # pixels lie on thin lines (more than 8 grey levels off the horizontal median of this width,
    # three pixels in a column): 0.023-0.046 in rain, at most 0.012 in sun and at night, 0.015 in
    # snow (13 of 600 frames over). The opening keeps dark thin lines, which a median takes too
    # (with the median night in rain drifted about 0.3 % more; BENCHMARKS.md)
    streak_width: int = ranged(3, 1, 63)
    streak_fraction: float = ranged(0.012, 0.0, 1.0)
    # stereo points whose 5x5 left and right patches at the found disparity correlate worse than
    # this (1 - ZNCC) are dropped: mismatches, occlusions, and matches pulled by rain streaks (2: off)
    max_stereo_dissimilarity: float = ranged(0.05, 0.0, 2.0)
    # how stereo matching demosaics the Bayer images (simworld.traversal.DEMOSAIC): on the
    # simulator's renders bilinear gave disparities biased +0.017 (sun) to +0.035 px (rain) and
    # steps 0.5-2 % short, VNG less (rain drift 2.30 -> 1.42 %; BENCHMARKS.md). Tracking and the
    # window adjustment keep bilinear: with VNG's images the adjustment's basin was narrower
    stereo_demosaic: str = choice("vng", *DEMOSAIC)


@dataclasses.dataclass
class Keyframe:
    index: int
    pose: np.ndarray  # camera-to-world
    xy: np.ndarray  # (N, 2) pixel index coordinates in the keyframe
    depth: np.ndarray  # (N,) metres along the optical axis
    sigma: np.ndarray  # (N,) accuracy of each depth as a stereo disparity, pixels
    image: np.ndarray  # grey float32, full resolution
    refs: list  # per pyramid level: reference intensities (N,)
    K: np.ndarray  # index-coordinate intrinsics (index_intrinsics)
    followers: list = dataclasses.field(
        default_factory=list
    )  # (index, image, T_cw) tracked after it
    refined: bool = False
    levels: list = None  # per finest tracking-pyramid level the window adjustment reads (H, W, 3):
    #                         the level, its x and y gradients
    affine: tuple = (1.0, 0.0)  # its brightness (a, b) as tracking estimated it
    # per point: the contrast normalisation's gain there (tracking_gain), which the depth priors
    # of tracking and of the window adjustment carry into the normalised images' grey levels
    gain: np.ndarray = None

    def depth_prior(self, fb, photometric_sigma):
        """Each point's inverse-depth prior weight in the tracking images' grey levels (tracking and
        the window adjustment: recon.depth_refine.inverse_depth_prior times the gain squared)."""
        return inverse_depth_prior(self.sigma, fb, photometric_sigma) * self.gain**2

    @property
    def world(self):
        return self.pose[:3, :3] @ backproject(self.K, self.xy, self.depth).T + self.pose[:3, 3:4]


def _to_level(xy, level):
    return xy / 2.0**level  # index coordinates, as index_intrinsics


def _references(pyr, xy):
    """Intensities of full-resolution pixels xy at every pyramid level."""
    return [
        sample(p, np.clip(_to_level(xy, lv), 0, np.array(p.shape[::-1]) - 2.001))
        for lv, p in enumerate(pyr)
    ]


def horizontal_median(img, width):
    """Median over `width` (odd) horizontally adjacent pixels: removes vertical lines narrower
    than width / 2 + 1 pixels and keeps edges of every direction."""
    if width <= 1:
        return img
    r = width // 2
    pad = np.pad(img, ((0, 0), (r, r)), mode="edge")
    shifted = [pad[:, k : k + img.shape[1]] for k in range(width)]
    if width == 3:
        a, b, c = shifted
        return np.maximum(np.minimum(a, b), np.minimum(np.maximum(a, b), c))
    return np.median(np.stack(shifted), axis=0).astype(img.dtype)


def horizontal_opening(img, width):
    """Grey opening by `width` horizontally adjacent pixels: bright features narrower than that
    (rain streaks) take their surroundings' level; dark ones and wider ones are kept."""
    if width <= 1:
        return img
    return cv2.morphologyEx(img, cv2.MORPH_OPEN, np.ones((1, width), np.uint8))


def streak_fraction(img, width, level=8.0):
    """Fraction of pixels on thin vertical lines: more than `level` grey levels off the
    horizontal median, and so are the pixels above and below."""
    off = np.abs(img - horizontal_median(img, width)) > level
    return float(np.count_nonzero(off[1:-1] & off[:-2] & off[2:])) / off.size


def _contrast(img, sigma, floor, scale):
    """I - G*I and the gain scale / (sqrt(G*(I - G*I)^2) + floor) of local contrast normalisation."""
    d = img - cv2.GaussianBlur(img, (0, 0), sigma)
    return d, scale / (np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma)) + floor)


def normalise_contrast(img, sigma, floor, scale):
    """Local contrast normalisation: scale * (I - G*I) / (sqrt(G*(I - G*I)^2) + floor) + 128."""
    d, gain = _contrast(img, sigma, floor, scale)
    return (d * gain + 128.0).astype(np.float32)


def tracking_gain(image, xy, config):
    """How much the tracking images' grey levels (tracking_pyramid, finest level) magnify image
    noise at full-resolution pixels xy: 1 without contrast normalisation. The depth priors are
    weighed against photometric_sigma raw grey levels of noise, which the normalised images
    magnify by the gain, so a prior's weight there is gain^2 times its raw one (at the pixels
    stereo-dso selects the gain is about 1-3.4)."""
    if config.contrast_sigma <= 0:
        return np.ones(len(xy))
    gain = _contrast(image, config.contrast_sigma, config.contrast_floor, config.contrast_scale)[1]
    xi = xy.astype(np.intp)
    return gain[xi[:, 1], xi[:, 0]].astype(np.float64)


def tracking_pyramid(image, config):
    """The pyramid the tracker aligns and keyframe references are sampled from."""
    pyr = pyramid(image, config.levels)
    if config.contrast_sigma <= 0:
        return pyr
    return [
        normalise_contrast(p, config.contrast_sigma, config.contrast_floor, config.contrast_scale)
        for p in pyr
    ]


def _stereo_dissimilarity(left, right, xy, disparity):
    """1 - ZNCC of the 5x5 patches around pixels xy in the left image and xy - (disparity, 0) in
    the right (0: identical up to gain and offset, 1: uncorrelated)."""
    pts = xy[:, None, :] + PATCH[None]
    q = pts.copy()
    q[..., 0] = np.clip(q[..., 0] - disparity[:, None], 0, right.shape[1] - 2.001)
    a = sample(left, pts.reshape(-1, 2)).reshape(len(xy), -1)
    b = sample(right, q.reshape(-1, 2)).reshape(len(xy), -1)
    a = a - a.mean(1, keepdims=True)
    b = b - b.mean(1, keepdims=True)
    return 1.0 - np.sum(a * b, 1) / np.sqrt(np.sum(a * a, 1) * np.sum(b * b, 1) + 1e-6)


def _with_gradients(img):
    return np.dstack([img, *_gradients(img)])


def _gradients(img):
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1) * 0.5
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1) * 0.5
    return gx, gy


class Tracker:
    """Direct image alignment of one frame against 3D points with reference intensities. A point is
    its keyframe's camera centre c, the ray r of its pixel (world frame, unit depth), its inverse
    depth rho (X = c + r / rho) and the weight of rho's prior."""

    def __init__(self, K, config):
        self.K = K
        self.cfg = config

    def align(self, pyr, points, refs, guesses, affine=(1.0, 0.0)):
        """Refines T_cw (world -> camera) and (a, b) so that I(project(T_cw X)) = a*ref + b, with
        the points' inverse depths free within their prior. `points`: (centres, rays, rho, prior):
        (N, 3), (N, 3), (N,), (N,). `guesses`: one T_cw or a list of them (DSO's motion hypotheses);
        each is aligned on the coarse levels and the one with the lowest cost is refined on the
        fine levels. Returns (T_cw, (a, b), stats dict); the adjusted depths are not kept (the
        keyframes' own refinement sets them)."""
        guesses = [guesses] if np.ndim(guesses) == 2 else list(guesses)
        grads = [_gradients(img) for img in pyr]
        top = len(pyr) - 1
        split = max(top - 1, 0)  # levels top..split are coarse
        best = None
        for T0 in guesses:
            T, a, b, rho, cost = self._levels(
                pyr, grads, points, refs, T0, affine, range(top, split - 1, -1)
            )
            # a later hypothesis must do clearly better: the no-motion one otherwise wins where
            # light moving with the car (headlights) or rain favours standing still
            if best is None or cost < best[4] * self.cfg.hypothesis_margin:
                best = (T, a, b, rho, cost)
        T, a, b, rho, _ = self._levels(
            pyr, grads, points, refs, best[0], affine, range(split - 1, -1, -1), start=best[1:4]
        )
        T = make_rigid(T)  # rounding off SO(3) would otherwise grow ~2.4x a frame
        centres, rays = points[:2]
        return T, (a, b), self._quality(pyr[0], centres + rays / rho[:, None], refs[0], T, a, b)

    def _levels(self, pyr, grads, points, refs, T_cw, affine, levels, start=None):
        """Gauss-Newton / Levenberg-Marquardt over the given pyramid levels, the inverse depths
        eliminated from each step by the Schur complement (each is one point's alone); returns
        T, a, b, the inverse depths and the mean robust cost at the last level."""
        cfg = self.cfg
        centres, rays, rho0, prior = points
        a, b, rho = start if start is not None else (*affine, rho0)
        T = T_cw.copy()
        cost = np.inf
        for level in levels:
            img = pyr[level]
            gx, gy = grads[level]
            Kl = index_intrinsics(self.K, level)
            ref = refs[level]
            lam = 1e-4
            previous = None
            for _ in range(cfg.iterations):
                res = self._residuals(img, gx, gy, Kl, centres, rays, rho, ref, T, a, b)
                if res is None:
                    cost = np.inf
                    break
                seen, r, J, J_rho, w = res
                off = rho[seen] - rho0[seen]
                cost = (float(np.sum(w * r * r)) + float(np.sum(prior[seen] * off * off))) / len(r)
                if previous is not None and cost > previous[0] * 1.0001:
                    # the step made it worse: undo it and damp more
                    cost, T, a, b, rho, (seen, r, J, J_rho, w) = previous
                    off = rho[seen] - rho0[seen]
                    lam *= 10
                else:
                    lam = max(lam / 2, 1e-6)
                # per point: H_dd (scalar), g_d and the coupling H_pd (8) with pose and brightness
                H_dd = (w * J_rho * J_rho + prior[seen]) * (1 + lam)
                g_d = w * J_rho * r + prior[seen] * off
                H_pd = J * (w * J_rho)[:, None]
                H = J.T @ (J * w[:, None])
                H[np.diag_indices(8)] *= 1 + lam
                H -= (H_pd / H_dd[:, None]).T @ H_pd
                g = J.T @ (w * r) - H_pd.T @ (g_d / H_dd)
                # brightness prior: (a, b) stay near the previous frame's unless the data insist
                n = len(r)
                H[6, 6] += cfg.affine_prior * n * 1e4
                H[7, 7] += cfg.affine_prior * n
                g[6] += cfg.affine_prior * n * 1e4 * (a - affine[0])
                g[7] += cfg.affine_prior * n * (b - affine[1])
                try:
                    delta = -np.linalg.solve(H, g)
                except np.linalg.LinAlgError:
                    break
                previous = (cost, T, a, b, rho, res)
                T = exp_se3(delta[:6]) @ T
                a, b = a + delta[6], b + delta[7]
                rho = rho.copy()
                rho[seen] = np.clip(
                    rho[seen] - (g_d + H_pd @ delta) / H_dd,
                    1.0 / (4 * cfg.max_depth),
                    1.0 / (0.25 * cfg.min_depth),
                )
                if np.abs(delta[:6]).max() < 1e-5:
                    break
        return T, a, b, rho, cost

    def _project(self, Kl, points, T, shape):
        Xc = points @ T[:3, :3].T + T[:3, 3]
        z = Xc[:, 2]
        front = z > 0.1
        zs = np.where(front, z, 1.0)
        u = Kl[0, 0] * Xc[:, 0] / zs + Kl[0, 2]
        v = Kl[1, 1] * Xc[:, 1] / zs + Kl[1, 2]
        h, w = shape
        inside = front & (u >= 1) & (u < w - 2) & (v >= 1) & (v < h - 2)
        return Xc, np.stack([u, v], axis=1), inside

    def _residuals(self, img, gx, gy, Kl, centres, rays, rho, ref, T, a, b):
        """Indices of the points in view, their residuals, Huber weights and derivatives by
        (pose, a, b) (N, 8) and by their inverse depth (N,)."""
        Xc, uv, inside = self._project(Kl, centres + rays / rho[:, None], T, img.shape)
        if inside.sum() < 8:
            return None
        seen = np.flatnonzero(inside)
        Xc, uv, ref = Xc[seen], uv[seen], ref[seen]
        r = sample(img, uv) - (a * ref + b)
        k = self.cfg.huber
        ar = np.abs(r)
        w = np.where(ar <= k, 1.0, k / np.maximum(ar, 1e-9))
        x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
        u = sample(gx, uv) * Kl[0, 0] / z
        v = sample(gy, uv) * Kl[1, 1] / z
        c = -(u * x + v * y) / z
        J = np.empty((len(r), 8))
        J[:, 0], J[:, 1], J[:, 2] = u, v, c
        J[:, 3] = y * c - z * v  # (X x (u, v, c)) components
        J[:, 4] = z * u - x * c
        J[:, 5] = x * v - y * u
        J[:, 6] = -ref
        J[:, 7] = -1.0
        dX = -(rays[seen] @ T[:3, :3].T) / (rho[seen] ** 2)[:, None]  # camera-frame d X / d rho
        return seen, r, J, u * dX[:, 0] + v * dX[:, 1] + c * dX[:, 2], w

    def _quality(self, img, points, ref, T, a, b):
        Kl = index_intrinsics(self.K, 0)
        _, uv, inside = self._project(Kl, points, T, img.shape)
        n_in = int(inside.sum())
        if n_in == 0:
            return dict(visible=0, visible_fraction=0.0, inliers=0.0, rmse=float("inf"))
        r = sample(img, uv[inside]) - (a * ref[inside] + b)
        good = np.abs(r) < 2 * self.cfg.huber
        return dict(
            visible=n_in,
            visible_fraction=n_in / len(points),
            inliers=float(good.mean()),
            rmse=float(np.sqrt(np.mean(r[good] ** 2))) if good.any() else float("inf"),
        )


class StereoDSO:
    """Frame-by-frame odometry over a traversal: `process(i)` for i = 0, 1, ..., then `finish()`
    and `reconstruction()`. `state()` / `restore()` checkpoint it between frames."""

    def __init__(self, traversal, config=None):
        self.t = traversal
        self.cfg = config or StereoDSOConfig()
        validate(self.cfg, "stereo-dso")  # a config built in code, as loading checks one
        self.K = traversal.intrinsics("left")
        self.baseline = traversal.baseline
        self.tracker = Tracker(self.K, self.cfg)
        n = len(traversal)
        self.poses = np.tile(np.eye(4), (n, 1, 1))
        self.valid = np.zeros(n, bool)
        self.keyframes = []  # Keyframe objects in the window
        self.kf_indices = []  # all keyframe frame indices
        self.points = {}  # keyframe index -> (N, 3) world points, final
        self.events = []  # tracking losses, re-initialisations, unusable frames
        self.affine = (1.0, 0.0)
        self.last_valid = None
        self._streaks = (None, False)  # (frame, whether its images get the streak opening)

    # -- public ----------------------------------------------------------------------------------
    def _grey(self, i, camera="left", demosaic="bilinear"):
        """Grey image of frame i, rain streaks removed where the left image has them."""
        img = grey(self.t.image(i, camera, demosaic))
        if self.cfg.streak_width <= 1:
            return img
        if self._streaks[0] != i:
            left = (
                img if (camera, demosaic) == ("left", "bilinear") else grey(self.t.image(i, "left"))
            )
            self._streaks = (
                i,
                streak_fraction(left, self.cfg.streak_width) > self.cfg.streak_fraction,
            )
        return horizontal_opening(img, self.cfg.streak_width) if self._streaks[1] else img

    def process(self, i):
        left = self._grey(i)
        pyr = tracking_pyramid(left, self.cfg)
        if not self.keyframes:
            self._initialise(i, left, pyr, reason="start" if self.last_valid is None else "lost")
        else:
            self._track(i, left, pyr)

    def finish(self):
        for kf in self.keyframes:
            self._retire(kf)
        self.keyframes = []

    def reconstruction(self, frames=None):
        n = len(self.t) if frames is None else frames
        kfs = sorted(self.points)
        xyz = np.concatenate([self.points[k] for k in kfs]) if kfs else np.zeros((0, 3))
        owner = (
            np.concatenate([np.full(len(self.points[k]), k) for k in kfs]) if kfs else np.zeros(0)
        )
        return Reconstruction(
            xyz, owner, self.t.timestamps[:n], self.poses[:n], self.valid[:n], self.kf_indices
        )

    def state(self, done):
        """Arrays that let `restore` continue after frame `done - 1` (images are re-read)."""
        kfs = sorted(self.points)
        win = self.keyframes
        return dict(
            done=done,
            poses=self.poses[:done],
            valid=self.valid[:done],
            kf_indices=np.array(self.kf_indices, np.int64),
            retired_index=np.array(kfs, np.int64),
            retired_count=np.array([len(self.points[k]) for k in kfs], np.int64),
            retired_xyz=np.concatenate([self.points[k] for k in kfs]) if kfs else np.zeros((0, 3)),
            window_index=np.array([k.index for k in win], np.int64),
            window_count=np.array([len(k.xy) for k in win], np.int64),
            window_xy=np.concatenate([k.xy for k in win]) if win else np.zeros((0, 2)),
            window_depth=np.concatenate([k.depth for k in win]) if win else np.zeros(0),
            window_sigma=np.concatenate([k.sigma for k in win]) if win else np.zeros(0),
            window_followers=np.array(json.dumps([[f[0] for f in k.followers] for k in win])),
            window_refined=np.array([k.refined for k in win], bool),
            window_affine=np.array([k.affine for k in win], np.float64).reshape(-1, 2),
            affine=np.array(self.affine),
            last_valid=-1 if self.last_valid is None else self.last_valid,
            events=np.array(json.dumps(self.events)),
        )

    def restore(self, st):
        done = int(st["done"])
        self.poses[:done], self.valid[:done] = st["poses"], st["valid"]
        self.kf_indices = [int(k) for k in st["kf_indices"]]
        off = np.concatenate([[0], np.cumsum(st["retired_count"])])
        self.points = {
            int(k): st["retired_xyz"][off[j] : off[j + 1]]
            for j, k in enumerate(st["retired_index"])
        }
        off = np.concatenate([[0], np.cumsum(st["window_count"])])
        self.keyframes = []
        for j, k in enumerate(st["window_index"]):
            k = int(k)
            left = self._grey(k)
            pyr = tracking_pyramid(left, self.cfg)
            xy = st["window_xy"][off[j] : off[j + 1]]
            self.keyframes.append(
                Keyframe(
                    k,
                    self.poses[k].copy(),
                    xy,
                    st["window_depth"][off[j] : off[j + 1]],
                    st["window_sigma"][off[j] : off[j + 1]],
                    left,
                    _references(pyr, xy),
                    index_intrinsics(self.K),
                    levels=self._window_levels(pyr),
                    affine=tuple(float(v) for v in st["window_affine"][j]),
                    gain=tracking_gain(left, xy, self.cfg),
                )
            )
        for kf, followers, refined in zip(
            self.keyframes, json.loads(str(st["window_followers"])), st["window_refined"]
        ):
            kf.followers = [(j, self._grey(j), invert_se3(self.poses[j])) for j in followers]
            kf.refined = bool(refined)
        self.affine = tuple(float(v) for v in st["affine"])
        self.last_valid = None if int(st["last_valid"]) < 0 else int(st["last_valid"])
        self.events = json.loads(str(st["events"]))
        return done

    # -- internals -------------------------------------------------------------------------------
    def _anchor(self, i):
        """Pose for a (re-)initialisation at frame i: the traversal's pose at the start, else the
        last tracked pose moved by the traversal's relative motion since then."""
        tp = self.t.poses
        if self.last_valid is None:
            return tp[i].copy()
        j = self.last_valid
        return make_rigid(self.poses[j] @ invert_se3(tp[j]) @ tp[i])

    def _event(self, i, kind, detail):
        ts = int(self.t.timestamps[i])
        self.events.append(dict(frame=int(i), timestamp=ts, event=kind, detail=detail))
        warnings.warn(f"{self.t.path}: frame {i} ({ts}): {kind}: {detail}", stacklevel=3)

    def _initialise(self, i, left, pyr, reason):
        kf = self._make_keyframe(i, left, pyr, self._anchor(i))
        if kf is None:
            return
        if reason != "start":
            self._event(i, "reinitialised", "tracking restarted from stereo")
        self._accept(i, kf.pose, left, keyframe=kf)

    def _make_keyframe(self, i, left, pyr, pose):
        cell = self.cfg.cell or max(2, round(6 * left.shape[1] / 640))
        xy = select_pixels(left, cell, threshold=self.cfg.gradient_threshold)
        if len(xy) < self.cfg.min_points:
            self._event(
                i, "unusable", f"only {len(xy)} textured pixels (black or textureless image)"
            )
            return None
        how = self.cfg.stereo_demosaic
        stereo_left = left if how == "bilinear" else self._grey(i, "left", how)
        right = self._grey(i, "right", how)
        z, sigma = self._stereo_depth(i, stereo_left, right, xy)
        ok = np.isfinite(z)
        if self.cfg.max_stereo_dissimilarity < 2:
            ok[ok] = (
                _stereo_dissimilarity(
                    stereo_left, right, xy[ok], self.K[0, 0] * self.baseline / z[ok]
                )
                <= self.cfg.max_stereo_dissimilarity
            )
        if ok.sum() < self.cfg.min_points:
            self._event(i, "unusable", f"only {int(ok.sum())} pixels with stereo depth")
            return None
        xy, z = xy[ok], z[ok]
        return Keyframe(
            i,
            pose.copy(),
            xy,
            z,
            sigma[ok],
            left,
            _references(pyr, xy),
            index_intrinsics(self.K),
            levels=self._window_levels(pyr),
            gain=tracking_gain(left, xy, self.cfg),
        )

    def _window_levels(self, pyr):
        """The pyramid levels the window adjustment reads, with their gradients (none when off)."""
        if self.cfg.window_iterations <= 0:
            return None
        return [_with_gradients(p) for p in pyr[: self.cfg.window_levels]]

    def _stereo_depth(self, i, left, right, xy):
        """Depth and disparity accuracy of frame i's pixels xy (bench/bench_stereo_dso.py puts the
        simulator's in, to tell the alignment's errors from the stereo's)."""
        return depth_at(
            left,
            right,
            xy,
            self.K,
            self.baseline,
            self.cfg.max_depth,
            self.cfg.min_depth,
            noise=self.cfg.photometric_sigma,
            sigma_floor=self.cfg.stereo_sigma_px,
        )

    def _window_points(self):
        """(centres, rays, inverse depths, depth priors) of the window's points, and their references."""
        centres = np.concatenate(
            [np.broadcast_to(kf.pose[:3, 3], (len(kf.xy), 3)) for kf in self.keyframes]
        )
        rays = np.concatenate(
            [
                backproject(kf.K, kf.xy, np.ones(len(kf.xy))) @ kf.pose[:3, :3].T
                for kf in self.keyframes
            ]
        )
        rho = np.concatenate([1.0 / kf.depth for kf in self.keyframes])
        fb = self.K[0, 0] * self.baseline
        prior = np.concatenate(
            [kf.depth_prior(fb, self.cfg.photometric_sigma) for kf in self.keyframes]
        )
        if not self.cfg.joint_depth:
            prior = np.full(len(prior), 1e30)  # too stiff for any step to move them
        refs = [
            np.concatenate([kf.refs[lv] for kf in self.keyframes]) for lv in range(self.cfg.levels)
        ]
        if len(rho) > self.cfg.max_points:
            # the newest keyframe's points first, the rest evenly thinned: deterministic
            keep = np.linspace(0, len(rho) - 1, self.cfg.max_points).astype(int)
            centres, rays, rho, prior, refs = (
                centres[keep],
                rays[keep],
                rho[keep],
                prior[keep],
                [r[keep] for r in refs],
            )
        return (centres, rays, rho, prior), refs

    def _track(self, i, left, pyr):
        cfg = self.cfg
        j = self.last_valid
        T_prev = invert_se3(self.poses[j])
        T_guess, turn = T_prev, 0.0
        if j is not None and j - 1 >= 0 and self.valid[j - 1]:
            motion = T_prev @ self.poses[j - 1]  # camera j-1 -> camera j, per frame
            turn = rotation_angle_deg(motion[:3, :3])
            if i - j == 1:
                T_guess = motion @ T_prev
        textured = int(np.count_nonzero(gradient_magnitude(left) > cfg.gradient_threshold))
        if textured < cfg.min_points:
            # a black or textureless frame: normalised, it is flat and would match many points
            self._lost(i, left, pyr, f"only {textured} textured pixels")
            return
        pts, refs = self._window_points()
        # hypotheses: constant velocity and no motion (DSO tries more); the coarsest level in turns
        # and for a second try (see StereoDSOConfig.levels)
        straight = cfg.levels > 2 and turn < cfg.coarsest_turn
        for top in (cfg.levels - 1, cfg.levels) if straight else (cfg.levels,):
            T, affine, st = self.tracker.align(
                pyr[:top], pts, refs[:top], [T_guess, T_prev], self.affine
            )
            pose = invert_se3(T)
            reason = self._failure(i, pose, T_guess, affine, st)
            if reason is None:
                break
        if reason is not None:
            self._lost(i, left, pyr, reason)
            return
        self.affine = affine
        last = self.keyframes[-1]
        moved = np.linalg.norm(pose[:3, 3] - last.pose[:3, 3])
        R_rel = last.pose[:3, :3].T @ pose[:3, :3]
        turned = rotation_angle_deg(R_rel)
        if (
            moved >= cfg.keyframe_distance
            or turned >= cfg.keyframe_angle
            or st["visible_fraction"] < cfg.keyframe_visible
        ):
            kf = self._make_keyframe(i, left, pyr, pose)
            if kf is not None:
                self._accept(i, pose, left, keyframe=kf)
                return
        self._accept(i, pose, left)

    def _failure(self, i, pose, T_guess, affine, st):
        """Why the alignment of frame i to `pose` counts as tracking lost, or None."""
        cfg = self.cfg
        jump = float(np.linalg.norm(pose[:3, 3] - invert_se3(T_guess)[:3, 3]))
        reason = None
        if st["visible"] < cfg.min_points:
            reason = f"only {st['visible']} window points in view"
        elif st["inliers"] < cfg.min_inliers:
            reason = f"{st['inliers']:.0%} photometric inliers"
        elif st["rmse"] > cfg.max_rmse:
            reason = f"residual {st['rmse']:.1f} grey levels"
        elif jump > cfg.max_jump or not np.all(np.isfinite(pose)):
            reason = f"pose jumped {jump:.2f} m from the prediction"
        elif not 0.3 < affine[0] < 3.0:
            reason = f"brightness gain {affine[0]:.2f} implausible"
        elif cfg.check_distance > 0:
            last = self.keyframes[-1]
            tp = self.t.poses
            ours = invert_se3(last.pose) @ pose
            theirs = invert_se3(tp[last.index]) @ tp[i]
            gap = float(np.linalg.norm(ours[:3, 3] - theirs[:3, 3]))
            R = theirs[:3, :3].T @ ours[:3, :3]
            angle = rotation_angle_deg(R)
            if gap > cfg.check_distance + cfg.check_fraction * np.linalg.norm(theirs[:3, 3]):
                reason = f"motion disagrees with the traversal's by {gap:.2f} m"
            elif cfg.check_angle > 0 and angle > cfg.check_angle:
                reason = f"rotation disagrees with the traversal's by {angle:.1f} degrees"
        return reason

    def _lost(self, i, left, pyr, reason):
        self._event(i, "tracking lost", reason)
        for kf in self.keyframes:
            self._retire(kf, lost=True)
        self.keyframes = []
        self.affine = (1.0, 0.0)
        self._initialise(i, left, pyr, reason="lost")

    def _accept(self, i, pose, left, keyframe=None):
        self.poses[i] = pose
        self.valid[i] = True
        self.last_valid = i
        if self.cfg.refine_depth:
            for kf in self.keyframes:
                if not kf.refined:
                    kf.followers.append((i, left, invert_se3(pose)))
                    if len(kf.followers) >= self.cfg.refine_frames:
                        self._refine(kf)
        if keyframe is None:
            return
        keyframe.affine = self.affine
        self.keyframes.append(keyframe)
        self.kf_indices.append(i)
        while len(self.keyframes) > self.cfg.window:
            self._retire(self.keyframes.pop(0))
        if self.cfg.window_iterations > 0 and len(self.keyframes) > 1:
            self._adjust_window()

    def _adjust_window(self):
        poses = adjust_window(
            self.keyframes,
            self.baseline,
            self.cfg,
            self.cfg.window_iterations,
            self.cfg.window_levels,
        )
        for kf, pose in zip(self.keyframes, poses):
            kf.pose = pose
            self.poses[kf.index] = pose
        moved = {kf.index for kf in self.keyframes}
        for kf in self.keyframes:
            kf.followers = [
                (j, img, invert_se3(self.poses[j]) if j in moved else T)
                for j, img, T in kf.followers
            ]

    def _refine(self, kf):
        if kf.followers and not kf.refined:
            refine_keyframe(kf, kf.followers, self.baseline, self.cfg)
        kf.refined, kf.followers = True, []

    def _retire(self, kf, lost=False):
        """Moves a keyframe's points to the map. When tracking was lost, a keyframe that no later
        frame was tracked against is unverified and its points are dropped."""
        if lost and not kf.refined and not kf.followers:
            self._event(
                kf.index, "points dropped", f"{len(kf.xy)} points of an unverified keyframe"
            )
            return
        if self.cfg.refine_depth:
            self._refine(kf)
        self.points[kf.index] = kf.world.T
