"""Built-in articulated silhouettes with ground truth (paper §2.3), and folder listing.

Every class is a tree of rigid parts joined by small joints: each part is a bar with a
rounded tip whose base narrows to a neck (the joint) inside its parent.  A pose draws the
joint angles at random within limits, then a random rotation and (optionally) a reflection of
the whole shape.  Each part's part-local → pixel transform is kept, so the ground-truth
correspondence of any point follows from the part it lies in.  No downloads.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ._checks import positive_int

__all__ = [
    "CLASSES",
    "ArticulatedShape",
    "articulated_shape",
    "make_dataset",
    "correspondence",
    "with_bar",
    "composite",
    "PartCase",
    "EXTRA_KINDS",
    "extra_part",
    "missing_part",
    "part_cases",
    "in_part",
    "image_paths",
]


@dataclasses.dataclass(frozen=True)
class _Part:
    parent: int  # -1 for the root
    length: float
    width: float
    rest: float  # angle to the parent's axis, degrees
    swing: float  # ± range of the joint angle around ``rest``, degrees
    attach: float = 1.0  # where on the parent's axis (fraction of its length)
    offset: float = 0.0  # across the parent's axis (fraction of its half width)


def _limb(
    parent, first, length=1.3, width=0.42, rest=0.0, swing=35.0, attach=1.0, offset=0.0, bend=45.0
):
    """Two-segment limb: (upper, lower), lower attached at the upper's tip."""
    return [
        _Part(parent, length, width, rest, swing, attach, offset),
        _Part(first, length * 0.9, width * 0.9, 0.0, bend),
    ]


def _classes() -> dict[str, list[_Part]]:
    human = [_Part(-1, 2.4, 1.1, 0, 0), _Part(0, 0.8, 0.75, 0, 20)]
    human += _limb(0, 2, rest=115, swing=30, attach=0.9, offset=0.55)
    human += _limb(0, 4, rest=-115, swing=30, attach=0.9, offset=-0.55)
    human += _limb(0, 6, length=1.5, width=0.5, rest=170, swing=8, attach=0.08, offset=0.5, bend=35)
    human += _limb(
        0, 8, length=1.5, width=0.5, rest=-170, swing=8, attach=0.08, offset=-0.5, bend=35
    )
    quad = [_Part(-1, 3.0, 1.0, 0, 0), _Part(0, 1.1, 0.55, 45, 25)]
    for k, at in enumerate((0.12, 0.88)):
        quad += _limb(
            0, 2 + 2 * k, length=1.1, width=0.4, rest=-90, swing=20, attach=at, offset=-0.6, bend=35
        )
    quad += [_Part(0, 1.0, 0.3, 200, 25, 0.0, 0.2)]
    star = [_Part(-1, 1.2, 1.2, 0, 0)]
    for k in range(5):
        star += _limb(0, 1 + 2 * k, length=1.4, width=0.38, rest=72 * k, swing=12, bend=40)
    tongs = [_Part(-1, 0.8, 0.8, 0, 0)]
    tongs += _limb(0, 1, length=1.8, width=0.36, rest=25, swing=8, attach=0.8, offset=0.6, bend=20)
    tongs += _limb(
        0, 3, length=1.8, width=0.36, rest=-25, swing=8, attach=0.8, offset=-0.6, bend=20
    )
    snake = [_Part(-1, 1.1, 0.5, 0, 0)] + [_Part(k, 1.1, 0.5, 0, 35) for k in range(5)]
    antler = [_Part(-1, 3.0, 0.6, 0, 0)]
    for k, (at, side) in enumerate(((0.45, 1), (0.75, -1), (1.0, 1))):
        antler += _limb(
            0,
            1 + 2 * k,
            length=0.9,
            width=0.34,
            rest=50 * side,
            swing=15,
            attach=at,
            offset=0.4 * side,
            bend=35,
        )
    return {
        "human": human,
        "quadruped": quad,
        "star": star,
        "tongs": tongs,
        "snake": snake,
        "antler": antler,
    }


_PARTS = _classes()
CLASSES: tuple[str, ...] = tuple(_PARTS)


@dataclasses.dataclass(frozen=True)
class ArticulatedShape:
    """One posed articulated silhouette.

    Attributes:
      mask: (H, W) bool foreground.
      labels: (H, W) int part index of every pixel (-1 for background; a joint pixel takes
        the child part).
      transforms: (K, 3, 3) homogeneous part-local (units) → pixel xy transforms.
      class_name: the class.
      angles: (K,) joint angles in degrees (relative to the parent).
    """

    mask: np.ndarray
    labels: np.ndarray
    transforms: np.ndarray
    class_name: str
    angles: np.ndarray


def _part_outline(part: _Part, neck: float, n_cap: int = 10) -> np.ndarray:
    """Counter-clockwise outline in part-local units: neck at x=0, rounded tip at x=length."""
    L, w = part.length, part.width / 2.0
    n = min(neck * part.width, part.width) / 2.0
    flare = min(0.6 * part.width, 0.4 * L)
    tip = max(L - w, flare)
    cap = [(tip + w * np.cos(t), w * np.sin(t)) for t in np.linspace(-np.pi / 2, np.pi / 2, n_cap)]
    return np.array([(0.0, -n), (flare, -w), *cap, (flare, w), (0.0, n)])


def _rot(deg: float) -> np.ndarray:
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def _trans(x: float, y: float) -> np.ndarray:
    return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])


def _pose_transforms(parts: list[_Part], angles: np.ndarray) -> np.ndarray:
    T = np.zeros((len(parts), 3, 3))
    for k, p in enumerate(parts):
        if p.parent < 0:
            T[k] = _rot(angles[k])
        else:
            q = parts[p.parent]
            # attach=1 is the centre of the parent's rounded tip, so the joint is inside it
            joint = _trans(p.attach * (q.length - q.width / 2.0), p.offset * q.width / 2.0)
            T[k] = T[p.parent] @ joint @ _rot(angles[k])
    return T


def _apply(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:2, :2].T + T[:2, 2]


def articulated_shape(
    class_name: str,
    *,
    seed: int | np.random.Generator = 0,
    size: int = 160,
    rotate: bool = True,
    reflect: bool | None = None,
    neck: float = 0.45,
    max_tries: int = 200,
) -> ArticulatedShape:
    """A random pose of a built-in articulated class.

    Args:
      class_name: one of ``CLASSES``.
      seed: random seed or generator (pose, rotation, reflection).
      size: the larger extent of the rest pose in pixels (other poses keep the same scale).
      rotate: random global rotation.
      reflect: mirror the shape; ``None`` (default) flips a coin.
      neck: joint width as a fraction of the child's width (smaller = more ideal joints).

    Poses where non-adjacent parts touch are redrawn, so the topology never changes.
    """
    from scipy import ndimage
    from skimage.draw import polygon as draw_polygon

    if class_name not in _PARTS:
        raise ValueError(f"unknown class {class_name!r}; choose from {CLASSES}")
    rng = np.random.default_rng(seed)  # a Generator passes through
    parts = _PARTS[class_name]
    outlines = [_part_outline(p, neck if p.parent >= 0 else 1.0) for p in parts]
    # One pixel scale per class (from the rest pose), so all poses are isometric part by part.
    rest = np.concatenate(
        [
            _apply(T, o)
            for T, o in zip(_pose_transforms(parts, np.array([p.rest for p in parts])), outlines)
        ]
    )
    s = size / float(np.max(rest.max(0) - rest.min(0)))
    for _ in range(max_tries):
        angles = np.array([p.rest + rng.uniform(-p.swing, p.swing) for p in parts])
        G = _rot(rng.uniform(0, 360) if rotate else 0.0)
        flip = bool(rng.integers(2)) if reflect is None else reflect
        if flip:
            G = np.diag([-1.0, 1.0, 1.0]) @ G
        T = np.einsum("ij,kjl->kil", G, _pose_transforms(parts, angles))
        world = [_apply(T[k], o) for k, o in enumerate(outlines)]
        allpts = np.concatenate(world)
        lo, hi = allpts.min(0), allpts.max(0)
        margin = 4.0
        to_px = _trans(margin - s * lo[0], margin - s * lo[1]) @ np.diag([s, s, 1.0])
        H, W = (np.ceil(s * (hi - lo)) + 2 * margin + 1).astype(int)[::-1]
        labels = -np.ones((H, W), dtype=np.int64)
        part_masks = []
        for k, o in enumerate(world):
            px = _apply(to_px, o)
            rr, cc = draw_polygon(px[:, 1], px[:, 0], shape=(H, W))
            m = np.zeros((H, W), bool)
            m[rr, cc] = True
            part_masks.append(m)
        if _parts_collide(parts, part_masks):
            continue
        for k, m in enumerate(part_masks):  # children after parents: joints take the child
            labels[m] = k
        mask = ndimage.binary_fill_holes(labels >= 0)  # pixel gaps at joints are not holes
        if ndimage.label(mask)[1] != 1:
            continue
        if not np.all(labels[mask] >= 0):
            _, (ri, ci) = ndimage.distance_transform_edt(labels < 0, return_indices=True)
            labels = np.where(mask, labels[ri, ci], -1)
        return ArticulatedShape(
            mask, labels, np.einsum("ij,kjl->kil", to_px, T), class_name, angles
        )
    raise RuntimeError(f"no collision-free pose of {class_name!r} in {max_tries} tries")


def _parts_collide(parts: list[_Part], masks: list[np.ndarray]) -> bool:
    """True when two parts that are not parent and child touch (within 2 px) outside their
    parents: overlaps inside a common parent leave the silhouette's topology unchanged."""
    from scipy.ndimage import binary_dilation

    grown = [binary_dilation(m, iterations=2) for m in masks]
    for i in range(len(parts)):
        for j in range(i + 1, len(parts)):
            if parts[j].parent == i or parts[i].parent == j:
                continue
            touch = grown[i] & masks[j]
            for k in {parts[i].parent, parts[j].parent} - {-1}:
                touch &= ~masks[k]
            if touch.any():
                return True
    return False


def make_dataset(
    classes: tuple[str, ...] | list[str] = CLASSES, n_poses: int = 5, *, seed: int = 0, **kwargs
) -> list[ArticulatedShape]:
    """``n_poses`` random poses (with rotations and reflections) of each class, class-major."""
    if isinstance(n_poses, bool) or not isinstance(n_poses, (int, np.integer)) or n_poses < 1:
        raise ValueError(f"n_poses must be a positive integer, got {n_poses!r}")
    rng = np.random.default_rng(seed)
    return [articulated_shape(c, seed=rng, **kwargs) for c in classes for _ in range(n_poses)]


def correspondence(a: ArticulatedShape, b: ArticulatedShape, points_a: np.ndarray) -> np.ndarray:
    """Ground-truth images (n, 2) on ``b`` of points (n, 2) xy on ``a`` (same class).

    A point takes the part of its nearest foreground pixel of ``a``, is expressed in that
    part's local frame, and is mapped by the same part's transform in ``b``.
    """
    from scipy.ndimage import distance_transform_edt

    if a.class_name != b.class_name:
        raise ValueError(f"no correspondence between classes {a.class_name!r} and {b.class_name!r}")
    pts = np.asarray(points_a, dtype=np.float64)
    _, (ri, ci) = distance_transform_edt(~a.mask, return_indices=True)
    r = np.clip(np.rint(pts[:, 1]).astype(int), 0, a.mask.shape[0] - 1)
    c = np.clip(np.rint(pts[:, 0]).astype(int), 0, a.mask.shape[1] - 1)
    part = a.labels[ri[r, c], ci[r, c]]
    local = np.einsum(
        "nij,nj->ni", np.linalg.inv(a.transforms[part]), np.c_[pts, np.ones(len(pts))]
    )
    return np.einsum("nij,nj->ni", b.transforms[part], local)[:, :2]


def with_bar(
    mask: np.ndarray, length_fraction: float = 0.7, width: int = 7
) -> tuple[np.ndarray, int]:
    """The silhouette with an extra part: a straight bar ``width`` pixels wide and
    ``length_fraction`` × the mask's height long, attached upwards at its highest pixel (the
    image is padded on top).  Returns the new mask and the row above which the bar lies (the
    shape's own pixels are all below it), for partial-similarity experiments (§4)."""
    mask = np.asarray(mask, bool)
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        raise ValueError("empty mask")
    col, top = xs[np.argmin(ys)], ys.min()
    length = max(int(length_fraction * (ys.max() - ys.min())), 1)
    pad = length + 5
    out = np.pad(mask, ((pad, 0), (width, width)))
    col = col + width
    out[top + pad - length : top + pad + 3, col - width // 2 : col + width // 2 + 1] = True
    return out, int(top + pad - 1)


def composite(mask_a: np.ndarray, mask_b: np.ndarray, gap: int = 12, width: int = 7) -> np.ndarray:
    """One silhouette made of two: ``mask_b`` placed right of ``mask_a`` and joined to it by a
    straight ``width``-pixel bridge between a's rightmost and b's leftmost pixel (the paper's
    centaur, Fig. 5, in spirit: partially similar to each component)."""
    from scipy import ndimage

    (a,), (b,) = (_crop(np.asarray(m, bool), margin=0) for m in (mask_a, mask_b))
    margin = width + 2
    H = max(a.shape[0], b.shape[0]) + 2 * margin
    out = np.zeros((H, a.shape[1] + b.shape[1] + gap + 2 * margin), bool)
    ra, rb, cb = (H - a.shape[0]) // 2, (H - b.shape[0]) // 2, margin + a.shape[1] + gap
    out[ra : ra + a.shape[0], margin : margin + a.shape[1]] = a
    out[rb : rb + b.shape[0], cb : cb + b.shape[1]] = b
    ya, xa = np.nonzero(out[:, : cb - gap])
    yb, xb = np.nonzero(out[:, cb:])
    p, q = np.array([ya[xa.argmax()], xa.max()]), np.array([yb[xb.argmin()], xb.min() + cb])
    line = np.zeros_like(out)
    for t in np.linspace(0.0, 1.0, 4 * int(np.abs(q - p).sum()) + 2):
        r, c = np.rint(p + t * (q - p)).astype(int)
        line[r, c] = True
    return out | ndimage.binary_dilation(line, iterations=max(width // 2, 1))


#: the attached parts of ``extra_part``: a thin straight bar, a wider tapering blade, a thin
#: curved arc (the paper's centaurs hold a spear, a sword and a whip, §6.7).
EXTRA_KINDS = ("spear", "sword", "whip")

#: width ranges in pixels (for silhouettes of 200-500 pixels).
_WIDTHS = {"spear": (2.0, 5.0), "sword": (6.0, 12.0), "whip": (2.0, 4.0)}


@dataclasses.dataclass(frozen=True)
class PartCase:
    """A silhouette with an extra part attached or a part removed, and the ground truth.

    Attributes:
      mask: (H, W) bool, the modified silhouette (one component).
      base: (H, W) bool, the unmodified silhouette in the same frame.
      part: (H, W) bool, the extra part (pixels of ``mask`` not in ``base``) or the missing
        part (pixels of ``base`` not in ``mask``).
      kind: one of ``EXTRA_KINDS`` or "missing".
      width: the part's width at its base in pixels (0 for "missing").
      length: the part's length along its centre line in pixels (0 for "missing").
      twins: for "missing", (H, W) bool masks of the base's other limbs that are intrinsically
        the same as the cut one (the same parts, hanging at the same places of the same chain
        of parts from the root, e.g. the other arm): leaving out a twin instead is an equally
        exact answer.
      class_name: the built-in class of the base (``CLASSES``), "" for a base of your own.
    """

    mask: np.ndarray
    base: np.ndarray
    part: np.ndarray
    kind: str
    width: float = 0.0
    length: float = 0.0
    twins: tuple[np.ndarray, ...] = ()
    class_name: str = ""

    @property
    def share(self) -> float:
        """The part's area over the area of both silhouettes, ``mask`` and ``base`` (the
        partiality λ at which partial similarity can leave exactly the part out, eq. 18)."""
        return float(self.part.sum() / (self.mask.sum() + self.base.sum()))


def _diameter(mask: np.ndarray) -> float:
    """Largest Euclidean distance between two foreground pixels (pixels)."""
    from scipy.spatial import ConvexHull

    pts = np.argwhere(mask).astype(float)
    hull = pts[ConvexHull(pts).vertices]
    return float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))


def _stamp(shape, centre: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(H, W) bool union of discs of ``radius`` (n,) around the points ``centre`` (n, 2) (row,
    col), sampled densely along a centre line."""
    out = np.zeros(shape, bool)
    for (r, c), rad in zip(centre, radius):
        r0, r1 = int(np.floor(r - rad)), int(np.ceil(r + rad)) + 1
        c0, c1 = int(np.floor(c - rad)), int(np.ceil(c + rad)) + 1
        rr, cc = np.mgrid[max(r0, 0) : min(r1, shape[0]), max(c0, 0) : min(c1, shape[1])]
        out[rr, cc] |= (rr - r) ** 2 + (cc - c) ** 2 <= rad**2
    return out


def _crop(*masks: np.ndarray, margin: int = 4) -> list[np.ndarray]:
    """The masks cropped to the bounding box of their union, plus ``margin`` pixels."""
    ys, xs = np.nonzero(np.logical_or.reduce(masks))
    if len(ys) == 0:
        raise ValueError("empty mask")
    r0, c0 = max(ys.min() - margin, 0), max(xs.min() - margin, 0)
    return [m[r0 : ys.max() + margin + 1, c0 : xs.max() + margin + 1] for m in masks]


def extra_part(
    mask: np.ndarray,
    kind: str = "spear",
    *,
    seed: int | np.random.Generator = 0,
    width: float | None = None,
    length_fraction: float | None = None,
    max_tries: int = 500,
) -> PartCase:
    """``mask`` with a thin part attached at a random boundary point (on the body as well as
    at extremities), pointing away from the shape within ±45° of the outward normal, and
    touching the shape nowhere else (2 pixels clear of it beyond the attachment).

    Args:
      mask: (H, W) bool silhouette, one component.
      kind: "spear" (straight bar), "sword" (wider blade tapering to half its width) or
        "whip" (thin arc turning 60-150° along its length).
      seed: random seed or generator (point, direction, width, length, curvature).
      width: width in pixels at the attachment; default random in the kind's range
        (spear 2-5, sword 6-12, whip 2-4 pixels).
      length_fraction: length along the centre line over the shape's diameter; default
        random in [0.2, 0.8].
      max_tries: attachment points and directions tried before giving up.

    Returns a ``PartCase`` (the part's ground truth: ``mask & ~base``), cropped with a margin.
    """
    from scipy import ndimage

    if kind not in EXTRA_KINDS:
        raise ValueError(f"kind must be one of {EXTRA_KINDS}, got {kind!r}")
    base = np.asarray(mask, bool)
    if base.sum() < 10 or ndimage.label(base)[1] != 1:
        raise ValueError("extra_part needs a silhouette of one component (at least 10 pixels)")
    rng = np.random.default_rng(seed)  # a Generator passes through
    (base,) = _crop(base, margin=0)
    diameter = _diameter(base)
    w = float(width) if width is not None else rng.uniform(*_WIDTHS[kind])
    frac = float(length_fraction) if length_fraction is not None else rng.uniform(0.2, 0.8)
    if not w >= 1.0 or not 0.0 < frac <= 2.0:
        raise ValueError(f"width must be >= 1 pixel and length_fraction in (0, 2], got {w}, {frac}")
    length = frac * diameter
    pad = int(np.ceil(length + w)) + 6
    base = np.pad(base, pad)
    # Outward normals from the gradient of the blurred silhouette.
    smooth = ndimage.gaussian_filter(base.astype(float), sigma=max(2.0, 2 * w))
    gr, gc = np.gradient(smooth)
    boundary = np.argwhere(base & ~ndimage.binary_erosion(base))
    clear = ndimage.binary_dilation(base, iterations=2)
    step = 0.5
    s = np.arange(-(w / 2 + 1.5), length + step, step)  # from just inside the shape
    for _ in range(max_tries):
        p = boundary[rng.integers(len(boundary))].astype(float)
        normal = -np.array([gr[tuple(p.astype(int))], gc[tuple(p.astype(int))]])
        if not np.linalg.norm(normal) > 1e-9:
            continue
        heading = np.arctan2(normal[0], normal[1]) + np.deg2rad(rng.uniform(-45, 45))
        turn = np.deg2rad(rng.uniform(60, 150)) * rng.choice([-1, 1]) if kind == "whip" else 0.0
        theta = heading + turn * np.clip(s, 0, None) / length  # constant curvature
        direction = np.stack([np.sin(theta), np.cos(theta)], 1)
        steps = np.cumsum(np.diff(s)[:, None] * direction[:-1], axis=0)  # arc-length integral
        centre = p + s[0] * direction[0] + np.concatenate([np.zeros((1, 2)), steps])
        taper = 1.0 - 0.5 * np.clip(s, 0, None) / length if kind == "sword" else 1.0
        part = _stamp(base.shape, centre, np.broadcast_to(w / 2 * taper, s.shape)) & ~base
        far = np.hypot(*(np.argwhere(part) - p).T) > w + 4  # beyond the attachment
        if np.any(clear[tuple(np.argwhere(part)[far].T)]):
            continue  # it would touch the shape again (or overlap it)
        out = base | part
        if ndimage.label(out)[1] != 1:
            continue
        out, base_c, part = _crop(out, base, part)
        return PartCase(out, base_c, part, kind, width=w, length=length)
    raise RuntimeError(f"no free direction for a {kind} found in {max_tries} tries")


def missing_part(shape: ArticulatedShape, *, seed: int | np.random.Generator = 0) -> PartCase:
    """``shape`` with a random limb cut off at its joint (with everything attached beyond it):
    an occlusion.  The limb is any non-root part whose subtree holds 3-35 % of the area; its
    twins (``PartCase.twins``) are the other subtrees of the same parts hanging at the same
    places (mirrored) of the same chain of parts from the root."""
    from scipy import ndimage

    rng = np.random.default_rng(seed)  # a Generator passes through
    parts = _PARTS[shape.class_name]
    area = shape.mask.sum()
    subtrees = {}  # root part → (member parts, pixels)
    for k in range(1, len(parts)):
        members = [k]
        for j in range(k + 1, len(parts)):  # parents come before their children
            if parts[j].parent in members:
                members.append(j)
        subtrees[k] = members, np.isin(shape.labels, members)

    def dims(p: _Part):
        return p.length, p.width, p.attach, abs(p.offset)  # the offset's side mirrored

    def signature(k):
        """The subtree's intrinsic description: its parts (size, where each hangs, its parent
        within the subtree) and the chain of parts from its parent up to the root."""
        members, chain, j = subtrees[k][0], [], parts[k].parent
        while j > 0:
            chain.append(dims(parts[j]))
            j = parts[j].parent
        rows = [(*dims(parts[j]), members.index(parts[j].parent) if i else -1)
                for i, j in enumerate(members)]  # fmt: skip
        return tuple(chain), tuple(rows)

    limbs = [k for k, (_, cut) in subtrees.items() if 0.03 <= cut.sum() / area <= 0.35]
    if not limbs:
        raise ValueError(f"no limb of {shape.class_name!r} holds 3-35 % of its area")
    k = limbs[rng.integers(len(limbs))]
    cut = subtrees[k][1]
    twins = [subtrees[j][1] for j in subtrees if j != k and signature(j) == signature(k)]
    labels, n = ndimage.label(shape.mask & ~cut)
    keep = labels == 1 + np.argmax(ndimage.sum(np.ones_like(labels), labels, range(1, n + 1)))
    out, base, part, *twins = _crop(keep, shape.mask, shape.mask & ~keep, *twins)
    return PartCase(out, base, part, "missing", twins=tuple(twins), class_name=shape.class_name)


def part_cases(
    n: int,
    *,
    seed: int = 0,
    bases=None,
    kinds: tuple[str, ...] = (*EXTRA_KINDS, "missing"),
    sizes: tuple[int, int] = (200, 500),
):
    """``n`` generated partial-similarity cases (a reproducible family: case k uses the
    generator ``default_rng([seed, k])``), cycling through ``kinds``.

    ``bases``: silhouettes (bool masks) to attach extra parts to; default the built-in
    articulated classes posed at random at ``sizes`` pixels (their limbs are what "missing"
    cuts off, so "missing" needs the default bases).  Yields ``PartCase``s; ``n`` is checked
    at the call, not at the first case."""
    return _part_cases(positive_int(n, "n", 0), seed, bases, kinds, sizes)


def _part_cases(n: int, seed, bases, kinds, sizes):
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        kind = kinds[k % len(kinds)]
        if bases is None:
            name = CLASSES[rng.integers(len(CLASSES))]
            art = articulated_shape(name, seed=rng, size=int(rng.integers(*sizes)))
            base = art.mask
        else:
            if kind == "missing":
                raise ValueError("kind 'missing' needs the built-in articulated bases")
            base = np.asarray(bases[rng.integers(len(bases))], bool)
        if kind == "missing":
            yield missing_part(art, seed=rng)
        else:
            case = extra_part(base, kind, seed=rng)
            yield dataclasses.replace(case, class_name=name) if bases is None else case


def in_part(case: PartCase, points: np.ndarray, part: np.ndarray | None = None) -> np.ndarray:
    """(n,) bool: which of the ``points`` (n, 2) xy pixel coordinates of a shape loaded from
    ``case.mask`` (or ``case.base`` for a missing part) lie in ``case.part`` (or in ``part``,
    e.g. one of ``case.twins``): each point takes the label of its nearest pixel of the
    silhouette (boundary vertices lie between pixels)."""
    from scipy import ndimage

    silhouette = case.base if case.kind == "missing" else case.mask
    _, (ri, ci) = ndimage.distance_transform_edt(~silhouette, return_indices=True)
    r = np.clip(np.rint(points[:, 1]).astype(int), 0, silhouette.shape[0] - 1)
    c = np.clip(np.rint(points[:, 0]).astype(int), 0, silhouette.shape[1] - 1)
    return (case.part if part is None else part)[ri[r, c], ci[r, c]]


def image_paths(folder: str | os.PathLike) -> list[str]:
    """Image files of a folder, sorted by file name (the row order of distance matrices)."""
    from .preprocess.io import IMAGE_SUFFIXES

    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ValueError(f"not a directory: {folder!r}")
    names = sorted(n for n in os.listdir(folder) if n.lower().endswith(IMAGE_SUFFIXES))
    if not names:
        raise ValueError(f"no image files in {folder!r}")
    return [os.path.join(folder, n) for n in names]
