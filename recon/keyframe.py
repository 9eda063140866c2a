"""stereo-dso's keyframes: a frame's selected pixels with their stereo depths and accuracies, the
reference intensities the tracker aligns to, and the window's points in the form the tracker
takes them."""

import dataclasses

import numpy as np

from core.frames import backproject, index_intrinsics

from .depth_refine import inverse_depth_prior
from .dso_images import tracking_gain, with_gradients
from .pixels import sample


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
    # (index, image, T_cw) of the frames tracked after it, for its depth refinement
    followers: list = dataclasses.field(default_factory=list)
    refined: bool = False
    # per finest tracking-pyramid level the window adjustment reads (H, W, 3): the level, its x
    # and y gradients
    levels: list = None
    affine: tuple = (1.0, 0.0)  # its brightness (a, b) as tracking estimated it
    # per point: the contrast normalisation's gain there (tracking_gain), which the depth priors
    # of tracking and of the window adjustment carry into the normalised images' grey levels
    gain: np.ndarray = None

    @classmethod
    def at(cls, index, pose, xy, depth, sigma, left, pyr, K, config, affine=(1.0, 0.0)):
        """The keyframe of frame `index` (grey left image `left`, its tracking pyramid `pyr`,
        the traversal's intrinsics K) with points xy at `depth`, accurate to `sigma`."""
        return cls(
            index,
            pose.copy(),
            xy,
            depth,
            sigma,
            left,
            references(pyr, xy),
            index_intrinsics(K),
            levels=_window_levels(pyr, config),
            affine=affine,
            gain=tracking_gain(left, xy, config),
        )

    def depth_prior(self, fb, photometric_sigma):
        """Each point's inverse-depth prior weight in the tracking images' grey levels (tracking and
        the window adjustment: recon.depth_refine.inverse_depth_prior times the gain squared)."""
        return inverse_depth_prior(self.sigma, fb, photometric_sigma) * self.gain**2

    @property
    def world(self):
        return self.pose[:3, :3] @ backproject(self.K, self.xy, self.depth).T + self.pose[:3, 3:4]


def _window_levels(pyr, config):
    """The pyramid levels the window adjustment reads, with their gradients (none when off)."""
    if config.window_iterations <= 0:
        return None
    return [with_gradients(p) for p in pyr[: config.window_levels]]


def to_level(xy, level):
    return xy / 2.0**level  # index coordinates, as index_intrinsics


def references(pyr, xy):
    """Intensities of full-resolution pixels xy at every pyramid level."""
    return [
        sample(p, np.clip(to_level(xy, lv), 0, np.array(p.shape[::-1]) - 2.001))
        for lv, p in enumerate(pyr)
    ]


def window_points(keyframes, fb, config):
    """The window's points as the tracker takes them, (centres, rays, inverse depths, depth
    priors), and their reference intensities per level; at most config.max_points of them."""
    centres = np.concatenate([np.broadcast_to(kf.pose[:3, 3], (len(kf.xy), 3)) for kf in keyframes])
    rays = np.concatenate(
        [backproject(kf.K, kf.xy, np.ones(len(kf.xy))) @ kf.pose[:3, :3].T for kf in keyframes]
    )
    rho = np.concatenate([1.0 / kf.depth for kf in keyframes])
    prior = np.concatenate([kf.depth_prior(fb, config.photometric_sigma) for kf in keyframes])
    if not config.joint_depth:
        prior = np.full(len(prior), 1e30)  # too stiff for any step to move them
    refs = [np.concatenate([kf.refs[lv] for kf in keyframes]) for lv in range(config.levels)]
    if len(rho) > config.max_points:
        # the newest keyframe's points first, the rest evenly thinned: deterministic
        keep = np.linspace(0, len(rho) - 1, config.max_points).astype(int)
        centres, rays, rho, prior, refs = (
            centres[keep],
            rays[keep],
            rho[keep],
            prior[keep],
            [r[keep] for r in refs],
        )
    return (centres, rays, rho, prior), refs
