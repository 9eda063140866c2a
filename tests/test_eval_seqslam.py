"""SeqSLAM's stages against small matrices computed by hand from OpenSeqSLAM's MATLAB code."""

import numpy as np
import pytest

from eval.baselines.seqslam import (
    contrast_enhance,
    difference_matrix,
    find_matches,
    patch_normalize,
    trajectory_scores,
    velocities,
)


def test_patch_normalize_hand_computed():
    img = np.zeros((8, 16))
    img[:, :8] = 50  # constant block: std 0 -> NaN -> 0 in uint8
    img[:4, 8:] = 0  # half 0, half 10: mean 5, std(N-1) = sqrt(64*25/63)
    img[4:, 8:] = 10
    out = patch_normalize(img, 8)
    assert out.dtype == np.uint8
    assert (out[:, :8] == 0).all()
    # (0-5)/5.0395 = -0.992 -> round -1 -> 126;  +0.992 -> 128
    assert (out[:4, 8:] == 126).all() and (out[4:, 8:] == 128).all()
    # An outlier of z > 128 saturates at 255 (uint8 assignment), below -127 at 0.
    img = np.zeros((8, 8))
    img[0, 0] = 1e6
    out = patch_normalize(img, 8)
    assert out[0, 0] == 127 + 8  # z = 63/sqrt(64) = 7.875 -> 8 (MATLAB rounds half away)
    assert (out.ravel()[1:] == 127).all()  # -0.125 rounds to 0


def test_difference_matrix_divides_by_number_of_references():
    A = np.array([[0, 2], [0, 2]], float)  # 2 references (columns) of 2 pixels
    B = np.array([[1, 4, 0], [1, 0, 0]], float)  # 3 queries
    expected = np.array([[2, 4, 0], [2, 4, 4]]) / 2
    np.testing.assert_allclose(difference_matrix(A, B), expected)


def test_contrast_enhancement_hand_computed():
    D = np.array([[1.0, 4.0], [3.0, 2.0], [5.0, 6.0]])
    DD = contrast_enhance(D, R=2)  # windows: rows {0,1}, {0,1,2}, {1,2}
    s2 = np.sqrt(2)
    raw = np.array(
        [
            [(1 - 2) / s2, (4 - 3) / s2],
            [(3 - 3) / 2, (2 - 4) / np.std([4, 2, 6], ddof=1)],
            [(5 - 4) / s2, (6 - 4) / np.sqrt(8)],
        ]
    )
    np.testing.assert_allclose(DD, raw - raw.min())
    assert DD.min() == 0


def test_velocities_are_matlab_colon():
    np.testing.assert_allclose(velocities(10, 0.8, 1.2), [0.8, 0.9, 1.0, 1.1, 1.2])
    assert len(velocities(40, 0.8, 1.2)) == 17 and len(velocities(80, 0.8, 1.2)) == 33


def test_trajectory_scores_hand_computed():
    DD = np.arange(20, dtype=float).reshape(4, 5)  # 4 references x 5 queries
    # ds = 2, v = 1 only: score[s, N] = DD[s, N-1] + DD[s+1, N] + DD[s+2, N+1], inf past row 3.
    sc = trajectory_scores(DD, ds=2, vmin=1.0, vmax=1.0)
    assert np.isnan(sc[:, [0, 4]]).all()
    assert sc[0, 1] == DD[0, 0] + DD[1, 1] + DD[2, 2]
    assert sc[1, 3] == DD[1, 2] + DD[2, 3] + DD[3, 4]
    assert np.isinf(sc[2:, 1:4]).all()
    # v in {0.5, 1}: offsets floor(k v) = (0, 0, 1) or (0, 1, 2); the minimum is taken.
    sc = trajectory_scores(DD, ds=2, vmin=0.5, vmax=1.0)
    # from row 2, v = 1 runs past the last reference (inf): the slower trajectory's sum is left
    assert sc[2, 2] == DD[2, 1] + DD[2, 2] + DD[3, 3] == 41
    # rows growing by 5: the slower trajectory is the smaller, 0 + 1 + 7 against 0 + 6 + 12
    assert sc[0, 1] == DD[0, 0] + DD[0, 1] + DD[1, 2] == 8
    # rows shrinking by 5: the faster one is, 15 + 11 + 7 against 15 + 16 + 12
    up = trajectory_scores(DD[::-1], ds=2, vmin=0.5, vmax=1.0)
    assert up[0, 1] == DD[3, 0] + DD[2, 1] + DD[1, 2] == 33


def test_find_matches_ratio_and_centre():
    score = np.array([[5.0], [1.0], [4.0], [2.0], [8.0]])
    m = find_matches(score, ds=2, r_window=2)  # window around row 1: rows 0..2
    assert m[0, 0] == 1 + 1 and m[0, 1] == pytest.approx(1.0 / 2.0)
