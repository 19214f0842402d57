"""Image utilities the recorder and the cameras share (a module below both)."""

from __future__ import annotations

import numpy as np
from PIL import Image


def downsample(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-average an ``[H, W, 3]`` uint8 frame to ``size = (h, w)``; returns ``[3, h, w]``.

    An integer factor is an exact block mean (numpy); any other ratio uses Pillow's BOX
    filter, which is the same area average with fractional pixel weights.
    """
    h, w = size
    big_h, big_w = image.shape[:2]
    if (big_h, big_w) == (h, w):
        small = image
    elif big_h % h == 0 and big_w % w == 0:
        fh, fw = big_h // h, big_w // w
        acc = np.zeros((h, w, image.shape[2]), dtype=np.uint32)
        for i in range(fh):  # strided sums: ~10x faster than reshape().mean() on 2 cores
            for j in range(fw):
                acc += image[i::fh, j::fw]
        n = fh * fw
        small = ((acc + n // 2) // n).astype(np.uint8)
    else:
        small = np.asarray(Image.fromarray(image).resize((w, h), Image.Resampling.BOX))
    return np.ascontiguousarray(small.transpose(2, 0, 1))
