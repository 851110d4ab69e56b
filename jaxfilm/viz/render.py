"""Pictures of a film state: a lit, headless matplotlib rendering to PNG.

The film is drawn with two-sided Lambert lighting in its vertex colours on the outside and a
paler primer colour on its underside (so curled flakes show their back), over the bare metal
substrate (drawn slightly inside the object, so it shows wherever the film has flaked off or
curled away).
"""

from __future__ import annotations

import numpy as np

from .look import METAL, PAINT, UNDERSIDE

__all__ = ["render_state", "render_result", "render_frame", "render_mesh", "figure", "check_size",
           "inset_points", "PAINT", "METAL", "UNDERSIDE", "INSET", "MIN_SIZE", "MAX_SIZE"]

MIN_SIZE, MAX_SIZE = 16, 8192  # pixels per side (8192 x 8192 RGBA is a 256 MB canvas)

#: how far (in mean edge lengths) the metal is drawn inside the object's surface
INSET = 0.3


def inset_points(points, normals, mean_edge, inset=INSET) -> np.ndarray:
    """``points`` (N, 3) moved ``inset`` mean edge lengths (``mean_edge``, world units) against
    their unit ``normals`` (N, 3): the substrate drawn inside the object so that it does not
    z-fight with the film lying on it (pictures, exports). A zero normal leaves its point."""
    return (np.asarray(points, np.float64)
            - (inset * float(mean_edge)) * np.asarray(normals, np.float64))


def _normals(v, f):
    p = v[f]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def _view_dir(elev, azim):
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def check_size(size) -> tuple[int, int]:
    """``size`` as (width, height) in pixels, each an integer in MIN_SIZE .. MAX_SIZE."""
    from ..errors import JaxfilmError

    try:
        w, h = size
    except (TypeError, ValueError):
        raise JaxfilmError(f"size must be (width, height) in pixels, got {size!r}") from None
    for v in (w, h):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) \
                or not MIN_SIZE <= v <= MAX_SIZE:
            raise JaxfilmError(f"image size {w} x {h}: width and height must be whole numbers "
                               f"of pixels in {MIN_SIZE} .. {MAX_SIZE}")
    return int(w), int(h)


def render_mesh(layers, path=None, *, size=(800, 600), elev=35.0, azim=-60.0,
                light=(0.3, -0.5, 1.0), ortho=False, background="white", zoom=1.05):
    """Render triangle layers to a PNG (returns the RGB image as an (h, w, 3) uint8 array).

    layers: list of ``(vertices (V, 3), faces (F, 3), front (F, 3) colours, back (F, 3)
    colours)``; faces seen from behind use their back colour. Shading is two-sided Lambert.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    w, h = check_size(size)
    fig = figure(figsize=(w / 100, h / 100), dpi=100)
    fig.patch.set_facecolor(background)
    ax = fig.add_axes([0, 0, 1, 1], projection="3d")
    ax.set_facecolor(background)
    if ortho:
        ax.set_proj_type("ortho")
    ax.view_init(elev=elev, azim=azim)
    eye = _view_dir(elev, azim)
    l_dir = np.asarray(light, float)
    l_dir /= np.linalg.norm(l_dir)
    allv = np.concatenate([np.asarray(v) for v, *_ in layers if len(v)] or [np.zeros((1, 3))])
    polys, colours = [], []
    for v, f, front, back in layers:
        v = np.asarray(v, np.float64)
        f = np.asarray(f)
        if len(f) == 0:
            continue
        n = _normals(v, f)
        facing = n @ eye >= 0
        colour = np.where(facing[:, None], front, back)
        shade = 0.35 + 0.65 * np.abs(n @ l_dir)
        polys.append(v[f])
        colours.append(np.clip(colour * shade[:, None], 0.0, 1.0))
    if polys:
        # one collection, so matplotlib depth-sorts every triangle against every other
        rgb = np.concatenate(colours)
        ax.add_collection3d(Poly3DCollection(np.concatenate(polys), facecolors=rgb,
                                             edgecolors=rgb, linewidths=0.2))
    lo, hi = allv.min(0), allv.max(0)
    centre = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, 0.05 * ((hi - lo).max() or 1.0))
    for setter, c, r in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, half):
        setter(c - r, c + r)
    ax.set_box_aspect(tuple(half), zoom=zoom)
    ax.set_axis_off()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    if path is not None:
        fig.savefig(path, dpi=100, facecolor=background)
    return img


def figure(**kw):
    """A matplotlib figure on its own Agg canvas: no pyplot, so no global backend switch (a
    notebook's inline plots keep working) and nothing to close."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def render_state(model, state, path=None, *, vertex_colours=None, inset=INSET, **kw):
    """Render a :class:`jaxfilm.core.types.FilmState`: the remaining film over the metal.

    vertex_colours: optional (S, 3) colours of the film's outside (default: the paint colour).
    inset: how far (in mean edge lengths) the metal is drawn inside the object's surface.
    """
    x = np.asarray(state.x, np.float64)
    faces = np.asarray(state.faces)
    removed = np.asarray(state.removed)
    film = faces[~removed]
    if vertex_colours is None:
        front = np.broadcast_to(PAINT, (len(film), 3))
    else:
        front = np.asarray(vertex_colours, np.float64)[film].mean(axis=1)
    back = np.broadcast_to(UNDERSIDE, (len(film), 3))
    # the substrate: every face at its slots' rest positions, pushed inside along the normal
    metal_v = inset_points(state.rest_x, state.rest_normal,
                           np.asarray(model.edge_length_world).mean(), inset)
    metal = np.broadcast_to(METAL, (len(faces), 3))
    layers = [(metal_v, faces, metal, metal), (x, film, front, back)]
    return render_mesh(layers, path, **kw)


def render_result(result, path=None, **kw):
    """Render a run's final state (a :class:`jaxfilm.Result`), tinted by its stains when it has
    them: the picture ``jaxfilm run`` writes."""
    st = result.state
    colours = None
    if st.rust is not None:
        from ..stains import colours as stain_colours

        colours = np.asarray(stain_colours(st.rust, st.dust)[0])
    return render_state(result.model, st, path, vertex_colours=colours, **kw)


def render_frame(frame, path=None, *, inset=INSET, **kw):
    """Render a saved trajectory frame (:class:`jaxfilm.io.Frame`) over the metal."""
    g = frame.geometry
    film = frame.faces[~frame.removed]
    if "rust" in frame.stains and "dust" in frame.stains:
        from ..stains import colours

        rgb = np.asarray(colours(frame.stains["rust"], frame.stains["dust"])[0], np.float64)
        front = rgb[film].mean(axis=1)
    else:
        front = np.broadcast_to(PAINT, (len(film), 3))
    metal_v = inset_points(g.vertices, g.vertex_normals, g.edge_length.mean(), inset)
    metal = np.broadcast_to(METAL, (len(g.faces), 3))
    layers = [(metal_v, g.faces, metal, metal),
              (frame.positions, film, front, np.broadcast_to(UNDERSIDE, (len(film), 3)))]
    return render_mesh(layers, path, **kw)
