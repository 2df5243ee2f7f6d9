"""Frame preprocessing shared by the environment factory and the importers."""

from __future__ import annotations

import cv2
import numpy as np


def pool_and_resize(
    previous: np.ndarray, last: np.ndarray, size: int, max_pool: bool = True
) -> np.ndarray:
    """The agent's frame: max of two grey emulator screens, resized with OpenCV's INTER_AREA.

    For the same two screens this is what gymnasium's AtariPreprocessing computes (which
    screens a step pools is `datasets.env.AtariEnv`'s business; see docs/format.md).
    """
    screen = np.maximum(previous, last) if max_pool else last
    return cv2.resize(screen, (size, size), interpolation=cv2.INTER_AREA)


# ALE's greyscale screen: its palette stores, next to each NTSC colour, the luminance
# round(0.2989 R + 0.5870 G + 0.1140 B) (ColourPalette.cpp, `convertGrayscale`), so grey is a
# function of the RGB colour and this formula reproduces `ale.getScreenGrayscale()` exactly from
# `ale.getScreenRGB()`. OpenCV's COLOR_RGB2GRAY (0.299/0.587/0.114 in fixed point) happens to
# agree on all 128 NTSC colours but differs on about 1.3% of arbitrary colours.
def rgb_to_grey(rgb: np.ndarray) -> np.ndarray:
    """RGB screens (..., H, W, 3) uint8 -> the grey screens ALE gives for them, uint8."""
    if rgb.ndim < 3 or rgb.shape[-1] != 3:
        raise ValueError(f"expected RGB screens of shape (..., H, W, 3), got {rgb.shape}")
    c = rgb.astype(np.float64)
    lum = c[..., 0] * 0.2989 + c[..., 1] * 0.5870 + c[..., 2] * 0.1140  # the C code's order
    return np.floor(lum + 0.5).astype(np.uint8)  # C's round(): halves away from zero
