"""stereo-dso's checkpoint: what `StereoDSO.state` saves between frames so that `StereoDSO.restore`
goes on after an interrupted reconstruction (recon.reconstruct keeps it in progress.npz). Images
are not saved: they are read again. The arrays keep the names, order and dtypes of the first
format, so that a checkpoint written by an earlier version still resumes.

Ragged lists (points per keyframe) are stored as a count per item and one concatenated array:
retired_index/retired_count/retired_xyz (the map's points by keyframe), window_index/
window_count/window_xy/window_depth/window_sigma (the window's keyframes); per window keyframe
also window_followers (JSON), window_refined and window_affine."""

import dataclasses
import json

import numpy as np


@dataclasses.dataclass
class SavedKeyframe:
    """What a window keyframe holds beyond its frame's images."""

    index: int
    xy: np.ndarray  # (N, 2) pixel index coordinates
    depth: np.ndarray  # (N,) metres
    sigma: np.ndarray  # (N,) disparity accuracy, pixels
    followers: list  # frame indices tracked while it waits for its depth refinement
    refined: bool
    affine: tuple  # its brightness (a, b)


@dataclasses.dataclass
class Checkpoint:
    """The odometry after `done` frames."""

    done: int
    poses: np.ndarray  # (done, 4, 4) camera-to-world
    valid: np.ndarray  # (done,) tracked
    kf_indices: list  # every keyframe's frame index
    retired: dict  # keyframe index -> (N, 3) world points of the map
    window: list  # SavedKeyframe, oldest first
    affine: tuple  # the last frame's brightness (a, b)
    last_valid: int | None  # the last tracked frame
    events: list  # tracking losses, re-initialisations, unusable frames

    @classmethod
    def of(cls, vo, done):
        """The checkpoint of a StereoDSO `vo` (recon.stereo_dso) after `done` frames."""
        window = [
            SavedKeyframe(
                k.index, k.xy, k.depth, k.sigma, [f[0] for f in k.followers], k.refined, k.affine
            )
            for k in vo.keyframes
        ]
        return cls(
            done,
            vo.poses[:done],
            vo.valid[:done],
            vo.kf_indices,
            vo.points,
            window,
            vo.affine,
            vo.last_valid,
            vo.events,
        )

    def to_arrays(self):
        """The arrays of progress.npz (without recon.reconstruct's settings and seconds)."""
        w = self.window
        retired = sorted(self.retired)
        retired_count, retired_xyz = _pack([self.retired[k] for k in retired], (3,))
        window_count, window_xy = _pack([k.xy for k in w], (2,))
        return dict(
            done=self.done,
            poses=self.poses,
            valid=self.valid,
            kf_indices=np.array(self.kf_indices, np.int64),
            retired_index=np.array(retired, np.int64),
            retired_count=retired_count,
            retired_xyz=retired_xyz,
            window_index=np.array([k.index for k in w], np.int64),
            window_count=window_count,
            window_xy=window_xy,
            window_depth=_pack([k.depth for k in w], ())[1],
            window_sigma=_pack([k.sigma for k in w], ())[1],
            window_followers=np.array(json.dumps([k.followers for k in w])),
            window_refined=np.array([k.refined for k in w], bool),
            window_affine=np.array([k.affine for k in w], np.float64).reshape(-1, 2),
            affine=np.array(self.affine),
            last_valid=-1 if self.last_valid is None else self.last_valid,
            events=np.array(json.dumps(self.events)),
        )

    @classmethod
    def from_arrays(cls, st):
        """The checkpoint of progress.npz's arrays (a mapping: an NpzFile or to_arrays' dict)."""
        retired_xyz = _unpack(st["retired_count"], st["retired_xyz"])
        count = st["window_count"]
        xy, depth = _unpack(count, st["window_xy"]), _unpack(count, st["window_depth"])
        sigma = _unpack(count, st["window_sigma"])
        followers = json.loads(str(st["window_followers"]))
        window = [
            SavedKeyframe(
                int(k),
                xy[j],
                depth[j],
                sigma[j],
                followers[j],
                bool(st["window_refined"][j]),
                tuple(float(v) for v in st["window_affine"][j]),
            )
            for j, k in enumerate(st["window_index"])
        ]
        last_valid = int(st["last_valid"])
        return cls(
            done=int(st["done"]),
            poses=st["poses"],
            valid=st["valid"],
            kf_indices=[int(k) for k in st["kf_indices"]],
            retired={int(k): p for k, p in zip(st["retired_index"], retired_xyz)},
            window=window,
            affine=tuple(float(v) for v in st["affine"]),
            last_valid=None if last_valid < 0 else last_valid,
            events=json.loads(str(st["events"])),
        )


def _pack(parts, width):
    """(count per part, int64; the parts concatenated, (0, *width) when there are none)."""
    count = np.array([len(p) for p in parts], np.int64)
    return count, np.concatenate(parts) if parts else np.zeros((0, *width))


def _unpack(count, flat):
    """The parts of `flat` with `count` rows each, in order."""
    offsets = np.concatenate([[0], np.cumsum(count)])
    return [flat[offsets[j] : offsets[j + 1]] for j in range(len(count))]
