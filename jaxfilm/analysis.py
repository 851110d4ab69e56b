"""Metrics of saved frames (docs/model.md, "Measures") and per-frame tables. Plots of them are
in :mod:`jaxfilm.viz.plots`, exports of frames in :mod:`jaxfilm.export`.

Every metric takes a :class:`jaxfilm.io.Frame` (from a trajectory, from an in-memory
state with ``Frame.from_state``, or built by hand with :func:`build_frame`) and measures the rest
geometry: crack length uses rest edge lengths, areas use rest face areas.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .io import FACE_FILL, Frame, open_trajectory
from .observables import film_measures, fragment_labels

__all__ = ["crack_length", "crack_density", "area_fractions", "Fragments", "fragments",
           "size_distribution", "Junctions", "junctions", "peel_height", "flaking_grade",
           "ISO_4628_5", "metrics", "analyze", "format_table", "build_frame"]

#: reference flaked area fraction of ISO 4628-5 quantity grades 0 .. 5
ISO_4628_5 = (0.0, 0.001, 0.003, 0.01, 0.03, 0.15)


def crack_length(frame: Frame) -> float:
    """Total rest length of torn interior edges (world units)."""
    g = frame.geometry
    return float(g.edge_length[frame.torn & g.interior].sum())


def crack_density(frame: Frame) -> tuple[float, float]:
    """Crack length per film area: per world unit, and per mean edge length (dimensionless)."""
    m = _measures(frame)
    return float(m["crack_density"]), float(m["crack_density_per_edge"])


def area_fractions(frame: Frame) -> tuple[float, float]:
    """Separated fraction (faces with all corners separated, or removed) and flaked fraction
    (removed faces) of the film area."""
    m = _measures(frame)
    return float(m["separated_fraction"]), float(m["flaked_fraction"])


def _measures(frame: Frame) -> dict:
    g = frame.geometry
    alive = ~frame.removed
    sep = np.zeros(frame.faces.shape[0], bool)
    sep[alive] = frame.separated[frame.faces[alive]].all(axis=1)
    return film_measures(g.face_area, g.edge_length, g.interior, frame.torn, sep, frame.removed)


@dataclasses.dataclass
class Fragments:
    """Pieces of remaining film: faces joined through untorn interior edges.

    count: number of pieces; labels: (F,) piece of each face, -1 on removed faces;
    faces, area: (count,) faces and rest area of each piece, largest area first.
    """

    count: int
    labels: np.ndarray
    faces: np.ndarray
    area: np.ndarray


def fragments(frame: Frame) -> Fragments:
    """Connected pieces of the remaining film (:func:`jaxfilm.observables.fragment_labels`, as
    the run's ``fragments`` count), largest first."""
    g = frame.geometry
    n, labels = fragment_labels(frame.faces.shape[0], g.edge_faces[:, 0], g.edge_faces[:, 1],
                                g.interior & ~frame.torn, frame.removed)
    alive = ~frame.removed
    lab_alive = labels[alive]
    faces = np.bincount(lab_alive, minlength=n)
    area = np.bincount(lab_alive, weights=g.face_area[alive], minlength=n)
    order = np.argsort(-area, kind="stable")
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    labels[alive] = rank[lab_alive]
    return Fragments(int(n), labels, faces[order], area[order])


def size_distribution(frags: Fragments) -> tuple[np.ndarray, np.ndarray]:
    """Histogram of fragment sizes in faces over powers of two: (bin edges (B + 1,), counts (B,));
    bin i holds pieces of ``2**i <= faces < 2**(i + 1)``."""
    top = int(np.ceil(np.log2(max(int(frags.faces.max(initial=1)), 1) + 1)))
    edges = 2 ** np.arange(top + 1)
    counts, _ = np.histogram(frags.faces, bins=edges)
    return edges, counts


@dataclasses.dataclass
class Junctions:
    """Crack junctions: mesh vertices where three (T or Y) or more (X) torn edges meet.

    T, Y, X, ends: counts (ends: crack tips, vertices with one torn edge);
    vertices: kind -> (n,) mesh vertices; gaps: (T + Y, 3) angles (degrees) between the
    three branches, largest first, in the order of ``vertices['T']`` then ``vertices['Y']``.
    """

    T: int
    Y: int
    X: int
    ends: int
    vertices: dict
    gaps: np.ndarray


def junctions(frame: Frame, reach: int = 2, t_angle: float = 150.0) -> Junctions:
    """Classify crack junctions by angle: a three-way junction is a T when its largest angle
    between branches is at least ``t_angle`` degrees (two branches nearly in line), else a Y.
    Each branch's direction points from the junction to the vertex ``reach`` crack edges along
    it (stopping early at another junction or a tip), projected onto the substrate's tangent
    plane; ``reach > 1`` smooths the zig-zag of cracks that follow mesh edges. Only torn edges
    beside remaining film count: once both faces of an edge have flaked off it is no crack."""
    g = frame.geometry
    ef = np.maximum(g.edge_faces, 0)
    beside_film = ~(frame.removed[ef[:, 0]] & frame.removed[ef[:, 1]])
    e = g.edges[frame.torn & g.interior & beside_film]
    V = g.vertices.shape[0]
    deg = np.bincount(e.ravel(), minlength=V)
    nbrs = [[] for _ in range(V)]
    for a, b in e:
        nbrs[a].append(b)
        nbrs[b].append(a)
    kinds = {"T": [], "Y": [], "X": []}
    gaps = {"T": [], "Y": []}
    for j in np.flatnonzero(deg >= 3):
        if deg[j] > 3:
            kinds["X"].append(j)
            continue
        n = g.vertex_normals[j]
        dirs = []
        for u in nbrs[j]:
            prev, cur = j, u
            for _ in range(reach - 1):
                if deg[cur] != 2:
                    break
                nxt = next(w for w in nbrs[cur] if w != prev)
                if nxt == j:                  # a closed loop back to the junction
                    break
                prev, cur = cur, nxt
            d = g.vertices[cur] - g.vertices[j]
            d = d - (d @ n) * n
            if np.linalg.norm(d) < 1e-12 * (1.0 + np.abs(g.vertices[j]).max()):
                d = g.vertices[u] - g.vertices[j]
                d = d - (d @ n) * n
            dirs.append(d)
        e1 = dirs[0] / np.linalg.norm(dirs[0])
        e2 = np.cross(n, e1)
        theta = np.sort([np.arctan2(d @ e2, d @ e1) % (2 * np.pi) for d in dirs])
        gap = np.degrees(np.diff(np.append(theta, theta[0] + 2 * np.pi)))
        kind = "T" if gap.max() >= t_angle else "Y"
        kinds[kind].append(j)
        gaps[kind].append(np.sort(gap)[::-1])
    verts = {k: np.asarray(v, int) for k, v in kinds.items()}
    gap_arr = np.asarray(gaps["T"] + gaps["Y"], float).reshape(-1, 3)
    return Junctions(len(kinds["T"]), len(kinds["Y"]), len(kinds["X"]), int((deg == 1).sum()),
                     verts, gap_arr)


def median_piece(frame: Frame) -> float:
    """Area-weighted median piece size in faces: half the remaining film lies in pieces of at
    least this many faces (0 when nothing is left)."""
    fr = fragments(frame)
    if not fr.count:
        return 0.0
    order = np.argsort(fr.faces, kind="stable")
    cum = np.cumsum(fr.area[order])
    i = min(int(np.searchsorted(cum, 0.5 * cum[-1], side="right")), fr.count - 1)
    return float(fr.faces[order][i])


def dangling_ends(frame: Frame) -> int:
    """Crack tips that end in the film: vertices with one torn edge beside remaining film that
    touch neither the boundary nor a flaked face (a crack that runs into a boundary or a hole
    is not dangling)."""
    g = frame.geometry
    ef = np.maximum(g.edge_faces, 0)
    gone = frame.removed[ef[:, 0]] | (frame.removed[ef[:, 1]] & g.interior)
    torn = frame.torn & g.interior & ~(frame.removed[ef[:, 0]] & frame.removed[ef[:, 1]])
    V = g.vertices.shape[0]
    deg = np.bincount(g.edges[torn].ravel(), minlength=V)
    free = np.bincount(g.edges[~g.interior | gone].ravel(), minlength=V)
    return int(((deg == 1) & (free == 0)).sum())


def torn_beside_flakes(frame: Frame) -> float:
    """Fraction of the torn interior edges that border a flaked face (0 with no torn edge)."""
    g = frame.geometry
    ef = np.maximum(g.edge_faces, 0)
    torn = frame.torn & g.interior
    if not torn.any():
        return 0.0
    beside = frame.removed[ef[:, 0]] | frame.removed[ef[:, 1]]
    return float((torn & beside).sum() / torn.sum())


def peel_height(frame: Frame) -> np.ndarray:
    """(L,) height of each live slot above its substrate point, along the substrate normal
    (0 for attached film; world units)."""
    g = frame.geometry
    rest = g.vertices[frame.vertex]
    return ((frame.positions - rest) * g.vertex_normals[frame.vertex]).sum(axis=1)


def flaking_grade(flaked_fraction: float) -> int:
    """ISO 4628-5 flaking quantity grade: the largest grade whose reference flaked area
    (0: 0 %, 1: 0.1 %, 2: 0.3 %, 3: 1 %, 4: 3 %, 5: 15 %) the flaked fraction reaches."""
    f = float(flaked_fraction)
    if not (np.isfinite(f) and 0.0 <= f <= 1.0 + 1e-9):
        raise ValueError(f"flaked fraction must lie in [0, 1], got {flaked_fraction!r}")
    return max(i for i, ref in enumerate(ISO_4628_5) if f >= ref * (1 - 1e-9))


def metrics(frame: Frame, reach: int = 2, t_angle: float = 150.0) -> dict:
    """Every per-frame metric as a flat dict (the rows of ``jaxfilm analyze``)."""
    d, d_edge = crack_density(frame)
    sep, flaked = area_fractions(frame)
    fr = fragments(frame)
    j = junctions(frame, reach, t_angle)
    h = peel_height(frame)
    hs = h[frame.separated]
    return {"frame": frame.index, "step": frame.step, "time": frame.time, "crack_density": d,
            "crack_density_per_edge": d_edge, "separated_fraction": sep,
            "flaked_fraction": flaked, "iso_grade": flaking_grade(flaked),
            "fragments": fr.count,
            "largest_fragment": float(fr.area[0] / frame.geometry.face_area.sum())
            if fr.count else 0.0,
            "junctions_T": j.T, "junctions_Y": j.Y, "junctions_X": j.X, "crack_ends": j.ends,
            "dangling_ends": dangling_ends(frame), "median_piece": median_piece(frame),
            "torn_beside_flakes": torn_beside_flakes(frame),
            "peel_max": float(hs.max()) if hs.size else 0.0,
            "peel_mean": float(hs.mean()) if hs.size else 0.0}


def analyze(path_or_trajectory, every: int = 1, **kw) -> list[dict]:
    """:func:`metrics` of every ``every``-th frame of a trajectory (and always the last)."""
    own = not hasattr(path_or_trajectory, "frame")
    t = open_trajectory(path_or_trajectory) if own else path_or_trajectory
    try:
        idx = sorted(set(range(0, len(t), max(1, int(every)))) | {len(t) - 1})
        return [metrics(t.frame(i), **kw) for i in idx]
    finally:
        if own:
            t.close()


_COLUMNS = (("frame", "frame", "d"), ("step", "step", "d"), ("time", "time", ".4g"),
            ("crack/unit", "crack_density", ".4g"), ("crack/edge", "crack_density_per_edge",
                                                       ".4f"),
            ("sep %", "separated_fraction", ".2f"), ("flaked %", "flaked_fraction", ".3f"),
            ("ISO", "iso_grade", "d"), ("frags", "fragments", "d"),
            ("largest %", "largest_fragment", ".1f"), ("T", "junctions_T", "d"),
            ("Y", "junctions_Y", "d"), ("X", "junctions_X", "d"),
            ("median piece", "median_piece", ".0f"), ("by flakes %", "torn_beside_flakes", ".1f"),
            ("peel max", "peel_max", ".4g"))


def format_table(rows: list[dict], unit: str | None = None) -> str:
    """The rows as a fixed-width text table (fractions in percent). ``unit``: the mesh's length
    unit (:attr:`FilmGeometry.unit <jaxfilm.io.FilmGeometry.unit>`), named in the headers of
    the crack density (per unit length) and the peel height (a length)."""
    pct = {"separated_fraction", "flaked_fraction", "largest_fragment", "torn_beside_flakes"}
    heads = {"crack/unit": f"crack/{unit}", "peel max": f"peel max {unit}"} if unit else {}
    cells = [[heads.get(h, h) for h, _, _ in _COLUMNS]]
    for r in rows:
        cells.append([format(r[k] * (100 if k in pct else 1), f) for _, k, f in _COLUMNS])
    w = [max(len(c[i]) for c in cells) for i in range(len(_COLUMNS))]
    return "\n".join("  ".join(c.rjust(w[i]) for i, c in enumerate(row)) for row in cells)


def build_frame(vertices, faces, *, torn=(), removed=(), separated=None, positions=None,
                step: int = 0) -> Frame:
    """A frame on a hand-made mesh with no vertex splits (one slot per vertex).

    torn: mesh vertex pairs (a, b) of torn edges; removed: face indices; separated: (V,) bool
    (default: none); positions: (V, 3) (default: at rest)."""
    from .recording import film_geometry  # the physics' edge order (imports JAX)

    g = film_geometry(np.asarray(vertices, float), np.asarray(faces))
    V, F, E = g.vertices.shape[0], g.faces.shape[0], g.edges.shape[0]
    key = {tuple(sorted(map(int, e))): i for i, e in enumerate(g.edges)}
    torn_mask = np.zeros(E, bool)
    for a, b in torn:
        pair = tuple(sorted((int(a), int(b))))
        if pair not in key:
            raise ValueError(f"({a}, {b}) is not an edge of the mesh")
        torn_mask[key[pair]] = True
    rem = np.zeros(F, bool)
    rem[list(removed)] = True
    sep = np.zeros(V, bool) if separated is None else np.asarray(separated, bool)
    pos = g.vertices.copy() if positions is None else np.asarray(positions, float)
    return Frame(-1, step, float(step), pos, np.arange(V), np.where(rem[:, None], FACE_FILL,
                                                                    g.faces),
                 sep, torn_mask, rem, g)
