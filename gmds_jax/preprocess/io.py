"""Image files and arrays → binary foreground masks (host only, numpy)."""

from __future__ import annotations

import os
import warnings

import numpy as np

from .._checks import finite_number

__all__ = ["read_image", "binarize", "check_binarize_options"]

IMAGE_SUFFIXES = (".png", ".gif", ".bmp", ".pgm", ".ppm", ".pbm", ".tif", ".tiff", ".jpg", ".jpeg")
FOREGROUNDS = ("auto", "dark", "light")

# A silhouette has two levels plus anti-aliased edge pixels.  When more than this
# fraction of pixels sits far from both extremes, the image is a photograph or a
# grey-level picture, and a default threshold would be a silent guess.
_MAX_MIDTONE_FRACTION = 0.15
# Colour spread (fraction of full scale) below which the opaque pixels of an image with
# alpha count as one colour: the shape is then drawn by the alpha channel alone.
_UNIFORM_COLOUR = 0.1


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read an image file (PNG, GIF, BMP, PGM, TIFF, ...) into a 2-D grey or RGB(A) array.

    Palette images are expanded to RGBA; multi-frame files (GIF, TIFF) give their first frame.
    Raises ``ValueError`` for a missing or unreadable file.
    """
    from PIL import Image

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
    except Exception as err:  # PIL's decoders raise many types on damaged files (OSError, SyntaxError, struct.error, ...)
        raise ValueError(
            f"cannot read {path!r} as an image: {str(err) or type(err).__name__}"
        ) from err
    if arr.ndim == 0 or arr.size == 0:
        raise ValueError(f"image {path!r} has no pixels")
    return arr


def check_binarize_options(threshold, foreground, caller: str = "binarize") -> float | None:
    """``threshold`` (None or a finite number) as a float or None, after checking ``foreground``;
    ``ValueError`` naming ``caller`` otherwise."""
    if not isinstance(foreground, str) or foreground not in FOREGROUNDS:
        raise ValueError(
            f"{caller}: foreground must be 'auto', 'dark' or 'light', got {foreground!r}"
        )
    return None if threshold is None else finite_number(threshold, f"{caller}: threshold")


def _full_scale(a: np.ndarray) -> float:
    """The value of "opaque" / "white" in ``a``'s units."""
    return {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(
        a.dtype, max(1.0, float(a.max()))
    )


def _grey_levels(image: np.ndarray) -> tuple[np.ndarray, bool]:
    """(H, W) float64 levels to threshold, and whether they are a mask (high = shape).

    Bool and 0/1 arrays are masks.  An image with alpha whose opaque pixels share one colour
    (a white shape on a transparent background) is drawn by its alpha channel: that is the
    mask.  Otherwise colour is composited over white, so transparent = background."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim == 2:
        grey = a.astype(np.float64)
        return grey, a.dtype == bool or bool(np.all((grey == 0) | (grey == 1)))
    top = _full_scale(a)
    a = a.astype(np.float64)
    if a.shape[2] in (2, 4):
        alpha, colour = a[..., -1], a[..., :-1]
    else:
        alpha, colour = np.full(a.shape[:2], top), a
    grey = colour[..., 0] if colour.shape[2] == 1 else colour @ np.array([0.299, 0.587, 0.114])
    # Nearly opaque, not just visible: anti-aliased edges may carry premultiplied (darker) colour.
    opaque = grey[alpha >= 0.9 * alpha.max()]
    if alpha.min() < alpha.max() and np.ptp(opaque) <= _UNIFORM_COLOUR * top:
        return alpha, True
    return grey * (alpha / top) + top * (1.0 - alpha / top), False


def binarize(
    image: np.ndarray,
    *,
    threshold: float | None = None,
    foreground: str = "auto",
) -> np.ndarray:
    """Binary foreground mask (H, W) of a silhouette image.

    Args:
      image: (H, W) bool, 0/1, uint8/uint16 grey or float array, or (H, W, 2|3|4) grey+alpha,
        RGB or RGBA.  When the opaque pixels share one colour (e.g. a white shape on a
        transparent background), the alpha channel is the mask (opaque = shape); otherwise
        transparent pixels count as white.
      threshold: level separating the two classes, in the image's units (alpha's when the
        alpha channel is the mask).  Default: mid-grey, halfway between the darkest and
        brightest pixel, so anti-aliased edges split at the half-coverage contour and 3-level
        images split cleanly.
      foreground: ``"auto"``, ``"dark"`` (low values / False are the shape) or ``"light"``
        (high values / True).  ``"auto"``: in a mask (bool, 0/1, or alpha) True / 1 / opaque
        is the shape — unless it covers the whole image border, where it can only be a
        background around the False pixels (``skimage.data.horse()`` is a black horse stored
        as True = white); in a grey or colour image the class covering most of the border is
        the background (MPEG-7 is white on black, most other sets black on white), with a
        warning when the shape so chosen covers more than half of the image.

    Raises ``ValueError`` for a constant image, or a grey-level picture (many pixels far from
    both extremes) when no explicit threshold was given.
    """
    threshold = check_binarize_options(threshold, foreground)
    a = np.asarray(image)
    if a.dtype != bool and a.dtype.kind not in "iuf":
        raise ValueError(f"binarize: an image must hold real numbers or bools, got dtype {a.dtype}")
    if (
        a.ndim not in (2, 3)
        or min(a.shape[:2]) < 1
        or (a.ndim == 3 and a.shape[2] not in (1, 2, 3, 4))
    ):
        raise ValueError(
            f"binarize: expected an (H, W) grey image or an (H, W, 2|3|4) grey+alpha/RGB/RGBA image, got shape {a.shape}"
        )
    grey, is_mask = _grey_levels(a)
    if not np.all(np.isfinite(grey)):
        raise ValueError("image contains NaN or infinite values")
    lo, hi = float(grey.min()), float(grey.max())
    if hi == lo:
        raise ValueError(
            "image has a single grey level: there is no shape to separate from the background"
        )
    if threshold is None:
        threshold = 0.5 * (lo + hi)
        span = hi - lo
        midtone = np.mean((grey > lo + 0.25 * span) & (grey < hi - 0.25 * span))
        if midtone > _MAX_MIDTONE_FRACTION:
            raise ValueError(
                f"image is not a binary silhouette: {midtone:.0%} of its pixels are mid-grey; "
                "pass threshold= explicitly to binarise it"
            )
    light = grey > threshold
    chosen = foreground
    if foreground == "auto":
        border = np.concatenate([light[0], light[-1], light[1:-1, 0], light[1:-1, -1]])
        if is_mask:
            chosen = "dark" if border.all() else "light"
        else:
            chosen = "dark" if border.mean() >= 0.5 else "light"
    mask = ~light if chosen == "dark" else light
    if not mask.any():
        raise ValueError("empty mask: no foreground pixels after binarisation")
    if mask.all():
        raise ValueError("the whole image is foreground: no background around the shape")
    if foreground == "auto" and not is_mask and mask.mean() > 0.5:
        other = "light" if chosen == "dark" else "dark"
        warnings.warn(
            f"binarize: the {chosen} pixels were taken as the shape because the image border is mostly {other}, "
            f"but they cover {mask.mean():.0%} of the image; pass foreground='{other}' if the {other} pixels "
            f"are the shape (foreground='{chosen}' keeps this choice without a warning)",
            stacklevel=2,
        )
    return mask
