"""Image files and arrays → binary foreground masks (host only, numpy)."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["read_image", "binarize"]

IMAGE_SUFFIXES = (".png", ".gif", ".bmp", ".pgm", ".ppm", ".pbm", ".tif", ".tiff", ".jpg", ".jpeg")

# A silhouette has two levels plus anti-aliased edge pixels.  When more than this
# fraction of pixels sits far from both extremes, the image is a photograph or a
# grey-level picture, and a default threshold would be a silent guess.
_MAX_MIDTONE_FRACTION = 0.15


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file (PNG, GIF, BMP, PGM, TIFF, ...) into a 2-D grey or RGB(A) array.

    Palette images are expanded to RGBA; multi-frame files (GIF, TIFF) give their first frame.
    Raises ``ValueError`` for a missing or unreadable file.
    """
    from PIL import Image, UnidentifiedImageError

    path = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"no such image file: {path!r}")
    if os.path.isdir(path):
        raise ValueError(f"expected an image file, got a directory: {path!r}")
    try:
        with Image.open(path) as im:
            im.seek(0)
            if im.mode in ("P", "PA"):
                im = im.convert("RGBA")
            elif im.mode == "1":
                im = im.convert("L")
            elif im.mode not in ("L", "I;16", "I;16B", "I;16L", "I", "F", "RGB", "RGBA", "LA"):
                im = im.convert("RGB")
            arr = np.array(im)
    except (UnidentifiedImageError, OSError, SyntaxError) as err:
        raise ValueError(f"cannot read {path!r} as an image: {err}") from err
    if arr.ndim == 0 or arr.size == 0:
        raise ValueError(f"image {path!r} has no pixels")
    return arr


def _to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, C) array → float64 (H, W) grey levels in the input's units."""
    a = np.asarray(image)
    if a.ndim == 2:
        return a.astype(np.float64)
    if a.ndim != 3 or a.shape[2] not in (2, 3, 4):
        raise ValueError(f"expected a 2-D grey image or (H, W, 3|4) colour image, got shape {a.shape}")
    # full scale ("opaque" for alpha, "white" for compositing)
    top = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(a.dtype, max(1.0, float(a.max())))
    a = a.astype(np.float64)
    channels = a.shape[2]
    if channels in (2, 4):  # grey+alpha / RGBA: composite over white, so transparent = background
        alpha = a[..., -1] / top
        colour = a[..., :-1]
    else:
        alpha = np.ones(a.shape[:2])
        colour = a
    grey = colour[..., 0] if colour.shape[2] == 1 else colour @ np.array([0.299, 0.587, 0.114])
    return grey * alpha + top * (1.0 - alpha)


def binarize(
    image: np.ndarray,
    *,
    threshold: float | None = None,
    foreground: str = "auto",
) -> np.ndarray:
    """Binary foreground mask (H, W) of a silhouette image.

    Args:
      image: (H, W) bool, 0/1, uint8/uint16 grey or float array, or (H, W, 3|4) RGB(A).
        Transparent pixels count as white.
      threshold: grey level separating the two classes, in the image's units.  Default:
        mid-grey, halfway between the darkest and brightest pixel, so anti-aliased
        edges split at the half-coverage contour and 3-level images split cleanly.
      foreground: ``"auto"`` (the class covering most of the image border is background:
        MPEG-7 is white on black, most other sets black on white), ``"dark"`` or ``"light"``.

    Raises ``ValueError`` for a constant image, or a grey-level picture (many pixels far from
    both extremes) when no explicit threshold was given.
    """
    if foreground not in ("auto", "dark", "light"):
        raise ValueError(f"foreground must be 'auto', 'dark' or 'light', got {foreground!r}")
    a = np.asarray(image)
    if a.ndim not in (2, 3) or min(a.shape[:2]) < 1:
        raise ValueError(f"expected an (H, W) or (H, W, C) image, got shape {a.shape}")
    if a.dtype == bool:
        grey = a.astype(np.float64)
    elif a.dtype.kind in "iuf":
        grey = _to_grey(a)
    else:
        raise ValueError(f"unsupported image dtype {a.dtype}")
    if not np.all(np.isfinite(grey)):
        raise ValueError("image contains NaN or infinite values")
    lo, hi = float(grey.min()), float(grey.max())
    if hi == lo:
        raise ValueError("image has a single grey level: there is no shape to separate from the background")
    if threshold is None:
        threshold = 0.5 * (lo + hi)
        span = hi - lo
        midtone = np.mean((grey > lo + 0.25 * span) & (grey < hi - 0.25 * span))
        if midtone > _MAX_MIDTONE_FRACTION:
            raise ValueError(
                f"image is not a binary silhouette: {midtone:.0%} of its pixels are mid-grey; "
                "pass threshold= explicitly to binarise it"
            )
    elif not np.isfinite(threshold):
        raise ValueError(f"threshold must be finite, got {threshold}")
    light = grey > threshold
    if foreground == "auto":
        border = np.concatenate([light[0], light[-1], light[1:-1, 0], light[1:-1, -1]])
        foreground = "dark" if border.mean() >= 0.5 else "light"
    mask = ~light if foreground == "dark" else light
    if not mask.any():
        raise ValueError("empty mask: no foreground pixels after binarisation")
    if mask.all():
        raise ValueError("the whole image is foreground: no background around the shape")
    return mask
