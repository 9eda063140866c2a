"""`stereo-dso`: semi-dense stereo visual odometry in the spirit of stereo DSO (Engel et al.; Wang
et al.), in numpy/OpenCV, run frame by frame here. Its parts:

- recon.dso_images: rain streaks removed, the local-contrast-normalised tracking pyramid;
- recon.keyframe: keyframes, pixels selected on image gradients (edges included) with depth from
  the stereo pair (recon.stereo), refined by temporal stereo against the frames tracked while the
  keyframe is in the window (recon.depth_refine);
- recon.tracker: direct photometric alignment of each frame against the points of a sliding
  window of keyframes, their inverse depths free within their accuracy: with the depths taken as
  exact, their noise shortens every estimated step (errors in variables; 4-9 % of the distance at
  night at 320x240, where far points have 2-3 px of disparity and dark patches give it to 0.3 px);
- recon.window_ba: after each new keyframe, the window's keyframe poses and point depths adjusted
  jointly (DSO's windowed bundle adjustment without marginalisation);
- recon.stereo_dso_state: the checkpoint between frames; recon.stereo_dso_config: the settings.

A new keyframe when the camera moved or turned enough since the last one, or too few window
points remain in view. Tracking loss (too few inliers, too large residuals, an implausible jump,
or a motion that disagrees grossly with the traversal's INS/odometry) and frames where no keyframe
can be made (black or textureless images) are warned about by frame and recorded in the report;
tracking re-initialises from stereo at the next usable frame, placed by the traversal's own
relative motion since the last tracked frame. The trajectory starts at the traversal's first
pose, so points are in (drifting) world metres.
"""

import warnings

import numpy as np

from core.config import validate
from core.frames import invert_se3, make_rigid, rotation_angle_deg

from .cloud import Reconstruction
from .depth_refine import refine_keyframe
from .dso_images import GreyImages, tracking_pyramid
from .keyframe import Keyframe, window_points
from .pixels import gradient_magnitude, select_pixels
from .stereo import depth_at, stereo_dissimilarity
from .stereo_dso_config import StereoDSOConfig
from .stereo_dso_state import Checkpoint
from .tracker import Tracker, alignment_failure, disagreement
from .window_ba import adjust_window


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
        self._grey = GreyImages(traversal, self.cfg)  # _grey(i, camera, demosaic)

    # -- public ----------------------------------------------------------------------------------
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
        """Arrays that let `restore` continue after frame `done - 1` (recon.stereo_dso_state)."""
        return Checkpoint.of(self, done).to_arrays()

    def restore(self, st):
        """Goes on from the arrays of `state` (the window's images are read again); returns the
        number of frames done."""
        cp = Checkpoint.from_arrays(st)
        self.poses[: cp.done], self.valid[: cp.done] = cp.poses, cp.valid
        self.kf_indices, self.points = cp.kf_indices, cp.retired
        self.keyframes = []
        for saved in cp.window:
            left = self._grey(saved.index)
            self.keyframes.append(
                Keyframe.at(
                    saved.index,
                    self.poses[saved.index],
                    saved.xy,
                    saved.depth,
                    saved.sigma,
                    left,
                    tracking_pyramid(left, self.cfg),
                    self.K,
                    self.cfg,
                    affine=saved.affine,
                )
            )
        for kf, saved in zip(self.keyframes, cp.window):
            kf.followers = [(j, self._grey(j), invert_se3(self.poses[j])) for j in saved.followers]
            kf.refined = saved.refined
        self.affine, self.last_valid, self.events = cp.affine, cp.last_valid, cp.events
        return cp.done

    # -- images and keyframes --------------------------------------------------------------------
    def _make_keyframe(self, i, left, pyr, pose):
        """Frame i's keyframe at `pose`, or None (with an "unusable" event) when too few of its
        pixels have texture or a stereo depth."""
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
        fb, worst = self.K[0, 0] * self.baseline, self.cfg.max_stereo_dissimilarity
        if worst < 2:  # 2: the check is off
            ok[ok] = stereo_dissimilarity(stereo_left, right, xy[ok], fb / z[ok]) <= worst
        if ok.sum() < self.cfg.min_points:
            self._event(i, "unusable", f"only {int(ok.sum())} pixels with stereo depth")
            return None
        return Keyframe.at(i, pose, xy[ok], z[ok], sigma[ok], left, pyr, self.K, self.cfg)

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

    # -- tracking --------------------------------------------------------------------------------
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

    def _guess(self, i):
        """(T_cw guessed for frame i by constant velocity, or the last tracked one's; the last
        tracked one's; degrees the camera turned a frame before it)."""
        j = self.last_valid
        T_prev = invert_se3(self.poses[j])
        T_guess, turn = T_prev, 0.0
        if j is not None and j - 1 >= 0 and self.valid[j - 1]:
            motion = T_prev @ self.poses[j - 1]  # camera j-1 -> camera j, per frame
            turn = rotation_angle_deg(motion[:3, :3])
            if i - j == 1:
                T_guess = motion @ T_prev
        return T_guess, T_prev, turn

    def _track(self, i, left, pyr):
        cfg = self.cfg
        T_guess, T_prev, turn = self._guess(i)
        textured = int(np.count_nonzero(gradient_magnitude(left) > cfg.gradient_threshold))
        if textured < cfg.min_points:
            # a black or textureless frame: normalised, it is flat and would match many points
            self._lost(i, left, pyr, f"only {textured} textured pixels")
            return
        pts, refs = window_points(self.keyframes, self.K[0, 0] * self.baseline, cfg)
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
        kf = self._make_keyframe(i, left, pyr, pose) if self._needs_keyframe(pose, st) else None
        self._accept(i, pose, left, keyframe=kf)

    def _needs_keyframe(self, pose, st):
        """Whether the camera moved or turned enough since the last keyframe, or too few of the
        window's points are in view."""
        last = self.keyframes[-1]
        moved = np.linalg.norm(pose[:3, 3] - last.pose[:3, 3])
        turned = rotation_angle_deg(last.pose[:3, :3].T @ pose[:3, :3])
        return (
            moved >= self.cfg.keyframe_distance
            or turned >= self.cfg.keyframe_angle
            or st["visible_fraction"] < self.cfg.keyframe_visible
        )

    def _failure(self, i, pose, T_guess, affine, st):
        """Why the alignment of frame i to `pose` counts as tracking lost, or None."""
        reason = alignment_failure(self.cfg, st, pose, T_guess, affine)
        if reason is None and self.cfg.check_distance > 0:
            last, tp = self.keyframes[-1], self.t.poses
            ours = invert_se3(last.pose) @ pose
            reason = disagreement(self.cfg, ours, invert_se3(tp[last.index]) @ tp[i])
        return reason

    def _lost(self, i, left, pyr, reason):
        self._event(i, "tracking lost", reason)
        for kf in self.keyframes:
            self._retire(kf, lost=True)
        self.keyframes = []
        self.affine = (1.0, 0.0)
        self._initialise(i, left, pyr, reason="lost")

    # -- the window ------------------------------------------------------------------------------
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
