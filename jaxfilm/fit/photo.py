"""A crack photo as fit targets: crack spacing, cell area and its spread, T-junction share.

The image (PNG or any format scikit-image reads; greyscale, colour or binary) is a top-down view
of the film at a known scale: ``pixel_size`` is the side of one pixel in the mesh's length unit.
Cracks are separated from film with Otsu's threshold (dark cracks on light film, light on dark,
or ``auto``: the minority class), thinned to one-pixel centre lines (``skeletonize``); the
centre lines' length per image area is the crack density, ``2 / density`` the crack spacing.
The cells are the connected film regions between cracks (``label``, grown over the crack pixels
to the centre lines). How the image border is read (``border``): ``"window"`` (default) takes the
image as a window into a larger film, so the cells the border cuts are of unknown size: they are
left out, and each whole cell is weighted by the number of window positions that would show it
whole, ``1 / ((H - h - 1) (W - w - 1))`` for an ``h x w`` bounding box in an ``H x W`` image
(Miles-Lantuejoul minus sampling; without it big cells, which the border cuts more often, would be
under-counted); ``"film"`` takes the border as the film's own edge, so every cell counts whole,
as the model counts the pieces a mesh's boundary cuts. Junctions are the skeleton's
branch points, a three-way one a T when two of its branches are nearly in line (largest angle
between branches at least ``t_angle``), as :func:`jaxfilm.analysis.junctions` classifies the
model's.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from ..errors import JaxfilmError

__all__ = ["PhotoError", "PhotoMeasures", "read", "measure", "CRACKS", "BORDERS", "EXAMPLE",
           "EXAMPLE_PIXEL_SIZE", "EXAMPLE_BORDER"]

#: the example crack photo (made by fitting/make_crack_photo.py: the 1,500-face plate at step
#: 600 of a hard-model run) and its pixel size in metres
EXAMPLE = pathlib.Path(__file__).resolve().parent.parent / "data" / "plate_cracks.png"
EXAMPLE_PIXEL_SIZE = 0.0025
#: the example shows the whole plate: its border is the film's edge
EXAMPLE_BORDER = "film"

#: which pixels are cracks: the darker class, the lighter one, or the smaller of the two
CRACKS = ("auto", "dark", "light")
#: what the image border is: a window's edge into a larger film, or the film's own edge
BORDERS = ("window", "film")


class PhotoError(JaxfilmError, ValueError):
    """A crack image that cannot be read or measured, or a bad pixel size."""


@dataclasses.dataclass(frozen=True)
class PhotoMeasures:
    """What a crack image shows, in the mesh's units (``pixel_size`` per pixel).

    crack_density: centre-line crack length per image area (1 / unit); crack_spacing:
    ``2 / crack_density``; cell_area, cell_area_cv: mean area (unit squared) and coefficient of
    variation of the ``cells`` cells counted (under ``border``: see the module); T, Y, X: junction counts;
    t_junction_share: ``T / (T + Y)`` (None with no three-way junction); shape: (rows, cols).
    """

    crack_density: float
    crack_spacing: float
    cell_area: float
    cell_area_cv: float
    cells: int
    T: int
    Y: int
    X: int
    t_junction_share: float | None
    pixel_size: float
    shape: tuple
    border: str = "window"

    def values(self) -> dict:
        """The fit targets it gives (:class:`jaxfilm.fit.Target` keyword arguments)."""
        out = {"crack_spacing": self.crack_spacing, "cell_area": self.cell_area,
               "cell_area_cv": self.cell_area_cv}
        if self.t_junction_share is not None:
            out["t_junction_share"] = self.t_junction_share
        return out


def check_pixel_size(pixel_size, where: str = "") -> float:
    """A pixel size as a positive finite number, or a :class:`PhotoError` saying what to give."""
    if pixel_size is None:
        raise PhotoError(f"{where}a crack photo needs its pixel size: the side of one pixel in "
                         "the mesh's length unit (--pixel-size S, pixel_size = S)")
    if isinstance(pixel_size, bool) or not isinstance(pixel_size, (int, float, np.number)) \
            or not math.isfinite(pixel_size) or pixel_size <= 0:
        raise PhotoError(f"{where}pixel size must be a positive number (the mesh's length unit "
                         f"per pixel), got {pixel_size!r}")
    return float(pixel_size)


def read(path, pixel_size, cracks: str = "auto", border: str = "window", **kw) -> PhotoMeasures:
    """Read the crack image at ``path`` and :func:`measure` it."""
    import skimage.io

    pixel_size = check_pixel_size(pixel_size)
    path = pathlib.Path(path)
    try:
        image = skimage.io.imread(path)
    except FileNotFoundError:
        raise PhotoError(f"{path}: no such image") from None
    except Exception as exc:  # imageio raises many kinds on a file that is no image
        raise PhotoError(f"{path}: cannot read it as an image ({type(exc).__name__}: "
                         f"{exc})") from None
    try:
        return measure(image, pixel_size, cracks, border, **kw)
    except PhotoError as exc:
        raise PhotoError(f"{path}: {exc}") from None


def measure(image, pixel_size, cracks: str = "auto", border: str = "window", *,
            reach: float = 8.0, t_angle: float = 150.0, min_cell: int = 9,
            min_branch: int = 3) -> PhotoMeasures:
    """The crack measures of an image array: (H, W) grey, (H, W, 3|4) colour, or bool (True:
    crack). ``border``: ``"window"`` or ``"film"`` (see the module). ``reach``: pixels along each branch that set its direction at a junction;
    ``min_cell``: smaller film specks (pixels) are not cells; ``min_branch``: skeleton spurs
    shorter than this (pixels) are not branches."""
    import skimage.color
    import skimage.filters
    import skimage.measure
    import skimage.morphology
    import skimage.segmentation

    pixel_size = check_pixel_size(pixel_size)
    if cracks not in CRACKS:
        raise PhotoError(f"cracks must be one of {', '.join(CRACKS)}, got {cracks!r}")
    if border not in BORDERS:
        raise PhotoError(f"border must be one of {', '.join(BORDERS)}, got {border!r}")
    img = np.asarray(image)
    if img.dtype == bool:
        mask = img
    else:
        if img.ndim == 3 and img.shape[2] in (3, 4):
            img = skimage.color.rgb2gray(img[..., :3])
        if img.ndim != 2 or min(img.shape) < 3:
            raise PhotoError(f"expected a 2-D greyscale or colour image, got shape {img.shape}")
        img = img.astype(np.float64)
        if not np.isfinite(img).all() or img.max() - img.min() <= 1e-12 * max(abs(img).max(), 1):
            raise PhotoError("the image is one flat shade: no cracks to see")
        dark = img <= skimage.filters.threshold_otsu(img)
        if cracks == "auto":
            cracks = "dark" if dark.sum() <= (~dark).sum() else "light"
        mask = dark if cracks == "dark" else ~dark
    if not mask.any() or mask.all():
        raise PhotoError("no cracks found in the image" if not mask.any() else
                         "the whole image is crack: no film between cracks")
    skel = skimage.morphology.skeletonize(mask)
    H, W = mask.shape
    density = _length(skel) / (H * W * pixel_size)
    if density <= 0:
        raise PhotoError("no cracks found in the image (no crack line longer than a pixel)")
    cells = skimage.measure.label(~mask, connectivity=1)
    small = np.bincount(cells.ravel()) < min_cell
    small[0] = False
    cells[small[cells]] = 0
    cells = skimage.segmentation.expand_labels(cells, distance=H + W)
    counts = np.bincount(cells.ravel())
    labels = np.flatnonzero(counts)
    labels = labels[labels > 0]
    if border == "film":
        kept, weight = labels, np.ones(labels.size)
    else:
        cut = np.unique(np.concatenate([cells[0], cells[-1], cells[:, 0], cells[:, -1]]))
        kept = np.setdiff1d(labels, cut)
        if kept.size == 0:
            raise PhotoError("no closed cell inside the image: every film region touches the "
                             "border (crop less tightly, or the cracks do not close)")
        import scipy.ndimage as ndi

        boxes = ndi.find_objects(cells)
        h = np.array([boxes[k - 1][0].stop - boxes[k - 1][0].start for k in kept])
        w = np.array([boxes[k - 1][1].stop - boxes[k - 1][1].start for k in kept])
        weight = 1.0 / ((H - h - 1) * (W - w - 1))
    area = counts[kept] * pixel_size ** 2
    mean = float(np.average(area, weights=weight))
    cv = float(np.sqrt(np.average((area - mean) ** 2, weights=weight)) / mean)
    T, Y, X = _junctions(skel, reach, t_angle, min_branch)
    return PhotoMeasures(float(density), float(2.0 / density), mean, cv, int(kept.size), T, Y,
                         X, T / (T + Y) if T + Y else None, pixel_size, (H, W), border)


def _length(skel) -> float:
    """Centre-line length of a one-pixel skeleton, in pixels: a unit per orthogonal link,
    sqrt(2) per diagonal link not bridged by an orthogonal pair."""
    s = skel.astype(bool)
    n = (s[:, :-1] & s[:, 1:]).sum() + (s[:-1] & s[1:]).sum()
    a, b, c, d = s[:-1, :-1], s[:-1, 1:], s[1:, :-1], s[1:, 1:]
    diag = (a & d & ~b & ~c).sum() + (b & c & ~a & ~d).sum()
    return float(n + math.sqrt(2.0) * diag)


_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def _junctions(skel, reach, t_angle, min_branch):
    """(T, Y, X) counts of a skeleton's branch points: clusters of pixels with three or more
    skeleton neighbours, each with the branches (skeleton pieces between clusters) touching
    it; a branch's direction runs from the cluster's centre to the mean of its pixels within
    ``reach``."""
    import scipy.ndimage as ndi

    s = skel.astype(bool)
    nb = ndi.convolve(s.astype(np.int32), np.array([[1, 1, 1], [1, 0, 1], [1, 1, 1]]),
                      mode="constant") * s
    junc = s & (nb >= 3)
    jl, nj = ndi.label(junc, structure=np.ones((3, 3)))
    if nj == 0:
        return 0, 0, 0
    br = s & ~junc
    bl, nb_ = ndi.label(br, structure=np.ones((3, 3)))
    H, W = s.shape
    # (cluster, branch) pairs that touch
    jy, jx = np.nonzero(junc)
    pairs = set()
    for dy, dx in _NEIGHBOURS:
        y, x = jy + dy, jx + dx
        ok = (y >= 0) & (y < H) & (x >= 0) & (x < W)
        lab = bl[y[ok], x[ok]]
        for k, b in zip(jl[jy[ok], jx[ok]], lab):
            if b:
                pairs.add((int(k), int(b)))
    touching = {}
    for k, b in pairs:
        touching.setdefault(k, []).append(b)
    n_clusters = np.bincount([b for _, b in pairs], minlength=nb_ + 1)
    ends = br & (nb == 1)
    has_end = np.zeros(nb_ + 1, bool)
    has_end[np.unique(bl[ends])] = True
    sizes = np.bincount(bl.ravel(), minlength=nb_ + 1)
    by_label = ndi.value_indices(bl, ignore_value=0)
    centres = ndi.center_of_mass(junc, jl, range(1, nj + 1))
    T = Y = X = 0
    for k in range(1, nj + 1):
        c = np.asarray(centres[k - 1])
        dirs = []
        for b in touching.get(k, []):
            if has_end[b] and n_clusters[b] == 1 and sizes[b] < min_branch:
                continue  # a spur of the thinning, not a crack
            pts = np.stack(by_label[b], axis=1).astype(float)
            d = np.linalg.norm(pts - c, axis=1)
            near = pts[d <= reach] if (d <= reach).any() else pts
            dirs.append(near.mean(axis=0) - c)
        if len(dirs) >= 4:
            X += 1
        elif len(dirs) == 3:
            theta = np.sort([math.atan2(d[0], d[1]) % (2 * math.pi) for d in dirs])
            gap = np.degrees(np.diff(np.append(theta, theta[0] + 2 * math.pi)))
            if gap.max() >= t_angle:
                T += 1
            else:
                Y += 1
    return T, Y, X
