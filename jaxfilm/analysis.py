"""Metrics of saved frames (docs/model.md, "Measures"), per-frame tables and plots, and export of frames
(PLY/OBJ/GLB) and whole trajectories (XDMF sidecar for ParaView).

Every metric takes a :class:`jaxfilm.trajectory.Frame` (from a trajectory, from an in-memory
state with ``Frame.from_state``, or built by hand with :func:`build_frame`) and measures the rest
geometry: crack length uses rest edge lengths, areas use rest face areas.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np

from .errors import JaxfilmError
from .trajectory import FACE_FILL, STAINS, FilmGeometry, Frame, TrajectoryError, open_trajectory

__all__ = ["crack_length", "crack_density", "area_fractions", "Fragments", "fragments",
           "size_distribution", "Junctions", "junctions", "peel_height", "flaking_grade",
           "ISO_4628_5", "metrics", "analyze", "format_table", "plot", "build_frame",
           "export_frame", "write_xdmf"]

#: reference flaked area fraction of ISO 4628-5 quantity grades 0 .. 5
ISO_4628_5 = (0.0, 0.001, 0.003, 0.01, 0.03, 0.15)


def crack_length(frame: Frame) -> float:
    """Total rest length of torn interior edges (world units)."""
    g = frame.geometry
    return float(g.edge_length[frame.torn & g.interior].sum())


def crack_density(frame: Frame) -> tuple[float, float]:
    """Crack length per film area: per world unit, and per mean edge length (dimensionless)."""
    g = frame.geometry
    d = crack_length(frame) / float(g.face_area.sum())
    return d, d * float(g.edge_length.mean())


def area_fractions(frame: Frame) -> tuple[float, float]:
    """Separated fraction (faces with all corners separated, or removed) and flaked fraction
    (removed faces) of the film area."""
    area = frame.geometry.face_area
    sep = np.zeros(frame.faces.shape[0], bool)
    alive = ~frame.removed
    sep[alive] = frame.separated[frame.faces[alive]].all(axis=1)
    total = float(area.sum())
    return float(area[sep | frame.removed].sum()) / total, float(area[frame.removed].sum()) / total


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
    """Connected pieces of the remaining film (as ``jaxfilm.core.observables.fragment_count``)."""
    import scipy.sparse
    import scipy.sparse.csgraph

    g = frame.geometry
    F = frame.faces.shape[0]
    a, b = g.edge_faces[:, 0], g.edge_faces[:, 1]
    keep = g.interior & ~frame.torn
    keep[keep] &= ~frame.removed[a[keep]] & ~frame.removed[b[keep]]
    graph = scipy.sparse.coo_matrix((np.ones(keep.sum()), (a[keep], b[keep])), shape=(F, F))
    _, lab = scipy.sparse.csgraph.connected_components(graph, directed=False)
    alive = ~frame.removed
    uniq, lab_alive = np.unique(lab[alive], return_inverse=True)
    labels = np.full(F, -1)
    labels[alive] = lab_alive
    n = uniq.size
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
    unit (:attr:`FilmGeometry.unit <jaxfilm.reader.FilmGeometry.unit>`), named in the headers of
    the crack density (per unit length) and the peel height (a length)."""
    pct = {"separated_fraction", "flaked_fraction", "largest_fragment", "torn_beside_flakes"}
    heads = {"crack/unit": f"crack/{unit}", "peel max": f"peel max {unit}"} if unit else {}
    cells = [[heads.get(h, h) for h, _, _ in _COLUMNS]]
    for r in rows:
        cells.append([format(r[k] * (100 if k in pct else 1), f) for _, k, f in _COLUMNS])
    w = [max(len(c[i]) for c in cells) for i in range(len(_COLUMNS))]
    return "\n".join("  ".join(c.rjust(w[i]) for i, c in enumerate(row)) for row in cells)


def plot(trajectory, rows: list[dict], path=None):
    """The observables over time: per-step crack density and area fractions, and the
    per-frame fragments, junctions and peel height of ``rows``; a matplotlib Figure, written as
    PNG to ``path`` when given."""
    from .render import figure

    ps = trajectory.per_step
    t = {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}
    fig = figure(figsize=(10, 7))
    ax = fig.subplots(2, 2)
    ax[0, 0].plot(ps["step"], ps["crack_density_per_edge"], color="C3")
    ax[0, 0].set_ylabel("crack density (per mean edge)")
    ax[0, 1].plot(ps["step"], ps["separated_fraction"], label="separated")
    ax[0, 1].plot(ps["step"], ps["flaked_fraction"], label="flaked")
    ax[0, 1].set_ylabel("area fraction")
    ax[0, 1].legend()
    if rows:
        ax[1, 0].plot(t["step"], t["fragments"], "o-", label="fragments")
        ax[1, 0].plot(t["step"], t["junctions_T"], "s-", label="T junctions")
        ax[1, 0].plot(t["step"], t["junctions_Y"], "^-", label="Y junctions")
        ax[1, 0].legend()
        ax[1, 1].plot(t["step"], t["peel_max"], "o-", label="max")
        ax[1, 1].plot(t["step"], t["peel_mean"], "s-", label="mean over separated")
        ax[1, 1].legend()
    ax[1, 0].set_ylabel("count")
    ax[1, 1].set_ylabel(f"peel height ({trajectory.geometry.unit})")
    for a in ax.ravel():
        a.set_xlabel("step")
    fig.suptitle(trajectory.path.name)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig


def build_frame(vertices, faces, *, torn=(), removed=(), separated=None, positions=None,
                step: int = 0) -> Frame:
    """A frame on a hand-made mesh with no vertex splits (one slot per vertex).

    torn: mesh vertex pairs (a, b) of torn edges; removed: face indices; separated: (V,) bool
    (default: none); positions: (V, 3) (default: at rest)."""
    g = FilmGeometry.from_mesh(np.asarray(vertices, float), np.asarray(faces))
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


# ---------------------------------------------------------------------------------------------
# export


def export_frame(frame: Frame, path, *, substrate: bool = False, thickness: float = 0.0) -> None:
    """Write a frame as PLY, OBJ or GLB (by extension): the remaining film with the vertex
    colours of its look (:meth:`Frame.appearance <jaxfilm.reader.Frame.appearance>`, 8-bit
    RGBA) and unit vertex normals (:meth:`Frame.normals <jaxfilm.reader.Frame.normals>`); slots
    no remaining face uses are left out so every format keeps the same vertices.

    substrate: add the rest mesh (the metal object) in grey (:data:`jaxfilm.reader.METAL`),
    pushed :data:`jaxfilm.render.INSET` mean edge lengths inward along its vertex normals
    (:func:`jaxfilm.render.inset_points`, as pictures draw it) so it does not z-fight with the
    attached film: in a GLB a second geometry "substrate" beside "film"; in a PLY or OBJ one
    mesh, the substrate's vertices and faces after the film's.
    thickness: in mean edge lengths (0: off). Above 0 the film is written as a closed shell:
    its faces, a copy ``thickness`` mean edges behind them (against the normals, towards the
    substrate; wound the other way, normals reversed, in primer colour
    :data:`jaxfilm.render.UNDERSIDE`) and walls along every boundary edge (the rim, crack lips,
    flake edges) joining the two, so chip edges show in a renderer. Vertices: the film's, then
    the back copy's in the same order."""
    import trimesh

    from .reader import METAL, vertex_normals
    from .render import UNDERSIDE, inset_points

    path = pathlib.Path(path)
    if path.suffix.lower() not in (".ply", ".obj", ".glb"):
        raise TrajectoryError(f"{path}: unknown mesh format {path.suffix!r}; use .ply, .obj "
                              "or .glb")
    if isinstance(thickness, (bool, np.bool_)) or not isinstance(
            thickness, (int, float, np.integer, np.floating)) or not 0 <= thickness < np.inf:
        raise JaxfilmError(f"thickness must be a number of mean edge lengths >= 0, got "
                           f"{thickness!r}")
    g = frame.geometry
    ell = float(g.edge_length.mean())
    film = frame.to_trimesh(compact=True, look=True)
    if thickness > 0:
        v, f, n = film.vertices, film.faces, film.vertex_normals
        k = len(v)
        rim = film.edges[trimesh.grouping.group_rows(film.edges_sorted, require_count=1)]
        a, b = rim[:, 0], rim[:, 1]
        walls = np.concatenate([np.stack([a, a + k, b], 1), np.stack([b, a + k, b + k], 1)])
        film = trimesh.Trimesh(
            np.concatenate([v, inset_points(v, n, ell, thickness)]),
            np.concatenate([f, f[:, ::-1] + k, walls]),
            vertex_colors=np.concatenate([film.visual.vertex_colors,
                                          trimesh.visual.color.to_rgba(np.tile(UNDERSIDE,
                                                                               (k, 1)))]),
            vertex_normals=np.concatenate([n, -n]), process=False)
    parts = {"film": film}
    if substrate:
        parts["substrate"] = trimesh.Trimesh(
            inset_points(g.vertices, g.vertex_normals, ell), g.faces,
            vertex_colors=np.tile(METAL, (len(g.vertices), 1)),
            vertex_normals=vertex_normals(g.vertices, g.faces, g.vertex_normals), process=False)
    try:
        if path.suffix.lower() == ".glb":
            scene = trimesh.Scene()
            for name, m in parts.items():
                scene.add_geometry(m, node_name=name, geom_name=name)
            scene.export(str(path), file_type="glb", include_normals=True)
        else:
            m = trimesh.util.concatenate(list(parts.values())) if substrate else film
            opts = {"vertex_normal": True} if path.suffix.lower() == ".ply" else \
                {"include_normals": True}
            m.export(str(path), file_type=path.suffix.lower()[1:], **opts)
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot write it ({exc})") from None


def write_xdmf(h5path, out=None) -> pathlib.Path:
    """Write an XDMF 3 sidecar so ParaView opens the trajectory as a time series of triangle
    meshes, with ``separated`` (per point), ``removed`` (per cell) and any stains as attributes.
    It points into the HDF5 file (hyperslabs of ``position``, ``xdmf_faces``, ...; by a path
    relative to ``out``), holding no data itself. Default ``out``: the trajectory path with
    suffix ``.xdmf``."""
    h5path = pathlib.Path(h5path)
    out = pathlib.Path(out) if out is not None else h5path.with_suffix(".xdmf")
    with open_trajectory(h5path) as t:
        n = t.n_frames
        live = t._read("particles/film/n_live/value", slice(0, n))
        pos = t.f["particles/film/position/value"]
        S, pdt = pos.shape[1], pos.dtype.itemsize
        F = t.geometry.faces.shape[0]
        stains = [(k, t.f[f"particles/film/{k}/value"].dtype.itemsize) for k in STAINS
                  if k in t.f["particles/film"]]
        times = t.times
        rows = t._commit[5]
        row_of = np.searchsorted(t._read("jaxfilm/xdmf_faces/step", slice(0, rows)), t.steps,
                                 side="right") - 1
    src = pathlib.Path(os.path.relpath(h5path.resolve(), out.resolve().parent)).as_posix()

    def slab(key, i, count, full, ntype, prec):
        k = len(full)
        sel = [i] + [0] * (k - 1) + [1] * k + [1] + list(count)
        return (f'<DataItem ItemType="HyperSlab" Dimensions="{" ".join(map(str, count))}" '
                f'Type="HyperSlab"><DataItem Dimensions="3 {k}" Format="XML">'
                f'{" ".join(map(str, sel))}</DataItem>'
                f'<DataItem Dimensions="{" ".join(map(str, full))}" NumberType="{ntype}" '
                f'Precision="{prec}" Format="HDF">{src}:/{key}</DataItem></DataItem>')

    grids = []
    for i in range(n):
        L = int(live[i])
        attrs = [("separated", "Node", "particles/film/separated/value", (L,), (n, S), "UChar",
                  1), ("removed", "Cell", "connectivity/film/removed/value", (F,), (n, F),
                       "UChar", 1)]
        attrs += [(k, "Node", f"particles/film/{k}/value", (L,), (n, S), "Float", p)
                  for k, p in stains]
        a = "".join(f'<Attribute Name="{name}" AttributeType="Scalar" Center="{c}">'
                    f'{slab(key, i, cnt, full, nt, pr)}</Attribute>'
                    for name, c, key, cnt, full, nt, pr in attrs)
        grids.append(
            f'<Grid Name="frame {i}" GridType="Uniform"><Time Value="{float(times[i])!r}"/>'
            f'<Topology TopologyType="Triangle" NumberOfElements="{F}">'
            f'{slab("jaxfilm/xdmf_faces/value", row_of[i], (F, 3), (rows, F, 3), "Int", 4)}'
            f'</Topology>'
            f'<Geometry GeometryType="XYZ">'
            f'{slab("particles/film/position/value", i, (L, 3), (n, S, 3), "Float", pdt)}'
            f'</Geometry>{a}</Grid>')
    text = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>'
            '<Grid Name="film" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")
    tmp = out.with_name(out.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, out)
    except OSError as exc:
        raise TrajectoryError(f"{out}: cannot write the XDMF sidecar ({exc})") from None
    return out
