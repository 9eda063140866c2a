"""stereo-dso's image preparation: rain streaks removed (a horizontal grey opening in frames that
have them), local contrast normalisation of the tracking pyramid (so that light moving with the
car and dark images do not pull the alignment towards standing still), and image gradients."""

import cv2
import numpy as np

from .pixels import grey, pyramid


class GreyImages:
    """Grey images of a traversal's frames, rain streaks removed where the left image has them:
    `images(i, camera, demosaic)`."""

    def __init__(self, traversal, config):
        self.t, self.cfg = traversal, config
        self._streaks = (None, False)  # (frame, whether its images get the streak opening)

    def __call__(self, i, camera="left", demosaic="bilinear"):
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


def _local_contrast(img, sigma, floor, scale):
    """I - G*I and the gain scale / (sqrt(G*(I - G*I)^2) + floor) of local contrast
    normalisation."""
    d = img - cv2.GaussianBlur(img, (0, 0), sigma)
    return d, scale / (np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma)) + floor)


def normalise_contrast(img, sigma, floor, scale):
    """Local contrast normalisation: scale * (I - G*I) / (sqrt(G*(I - G*I)^2) + floor) + 128."""
    d, gain = _local_contrast(img, sigma, floor, scale)
    return (d * gain + 128.0).astype(np.float32)


def tracking_gain(image, xy, config):
    """How much the tracking images' grey levels (tracking_pyramid, finest level) magnify image
    noise at full-resolution pixels xy: 1 without contrast normalisation. The depth priors are
    weighed against photometric_sigma raw grey levels of noise, which the normalised images
    magnify by the gain, so a prior's weight there is gain^2 times its raw one (at the pixels
    stereo-dso selects the gain is about 1-3.4)."""
    if config.contrast_sigma <= 0:
        return np.ones(len(xy))
    gain = _local_contrast(
        image, config.contrast_sigma, config.contrast_floor, config.contrast_scale
    )[1]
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


def with_gradients(img):
    """(H, W, 3): the image and its x and y gradients, as the window adjustment samples them."""
    return np.dstack([img, *gradients(img)])


def gradients(img):
    """x and y gradients by central differences (half the difference of the two neighbours)."""
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=1) * 0.5
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=1) * 0.5
    return gx, gy
