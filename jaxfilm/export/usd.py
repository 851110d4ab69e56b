"""USD export of a trajectory (``jaxfilm export RUN.h5 OUT.usdc``): the whole saved run as one
time-sampled mesh, for taking a weathering run into Houdini, Blender or any USD tool.

The stage (``.usda`` text, ``.usdc`` or ``.usd`` binary crate)::

    /World                 Xform, the default prim
    /World/Film            Mesh: the paint film, time-sampled (below)
    /World/Substrate       Mesh: the rest mesh (the object the paint lies on), static, pushed
                           0.3 mean edge lengths inward (``jaxfilm.viz.render.inset_points``) so it
                           does not z-fight with the attached film
    /World/Looks/Paint     Material: UsdPreviewSurface reading the film's primvars
    /World/Looks/Metal     Material: grey metal, bound to the substrate

Time: the time code of a saved frame is its frame index (0 .. N-1; ``startTimeCode`` 0,
``endTimeCode`` N-1, 24 time codes per second), not its simulation step: frames are saved every
``save_every`` steps, and a viewer plays one frame per time code. The step (and the simulated
time) of each frame is the film's ``jaxfilm:step`` (``jaxfilm:time``) attribute, sampled at
the same time codes.

The film: ``points``, ``faceVertexCounts``, ``faceVertexIndices`` and ``extent`` hold one time
sample per frame, because the topology changes between frames (a crack splits a vertex into
copies, a flake removes faces; removed faces are not written). Point ``i`` is vertex slot ``i``
of the run in every sample: slots only ever get added, so point counts never fall, and the
points of slots no remaining face uses (under a flake that fell off) stay in the list, unused.
Where two frames have the same point count a viewer interpolates the points linearly between
them; otherwise it holds the earlier frame. Per-vertex primvars, sampled alike: ``displayColor``
(the look, :func:`jaxfilm.viz.look.appearance`: paint, darkened a little where the film has
separated from the metal, tinted by rust and dust when the run has stains; as linear RGB,
USD's convention, :func:`jaxfilm.viz.look.linear_rgb` of the display colours, so a DCC tool shows
the colours of jaxfilm's own pictures), ``st`` (texture coordinates from the slot's rest
position, so they stay put when a vertex splits), ``rust`` and ``dust`` (the stain amounts; zeros for a run without stains),
``roughness``, ``normals`` (area-weighted, from the frame's remaining faces:
:meth:`jaxfilm.io.Frame.normals`) and ``restPosition`` (the slot's substrate position: what
Houdini calls rest).

Units: ``upAxis`` is Z (jaxfilm's scenes are Z-up: the plate lies in z = 0 facing +z, the
bunny stands on z = 0) and ``metersPerUnit`` is that of the trajectory's length unit
(:attr:`jaxfilm.io.FilmGeometry.unit`, :func:`jaxfilm.units.meters_per_unit`: 1.0 for the
built-in scenes, which are in metres, 0.01 for a mesh run with ``--unit cm``); a trajectory
written before units were recorded reads as metres, so it exports with 1.0 as before. The
unit is also in the layer's ``customLayerData`` (``jaxfilm:unit``).

``pxr`` (the ``usd-core`` package: ``pip install 'jaxfilm[usd]'``) is imported only when a file
is written, so this module imports without it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pathlib

import numpy as np

from ..errors import JaxfilmError
from ..io import Frame, Trajectory, open_trajectory, vertex_normals
from ..units import meters_per_unit
from ..viz.look import METAL, PAINT, appearance, linear_rgb
from ..viz.render import inset_points

__all__ = ["export_usd", "UsdExport", "USD_SUFFIXES", "texture_coordinates",
           "TIME_CODES_PER_SECOND"]

#: output suffixes written as USD (``.usd`` and ``.usdc``: binary crate; ``.usda``: text)
USD_SUFFIXES = (".usd", ".usda", ".usdc")
#: playback rate of the time codes (one time code per saved frame)
TIME_CODES_PER_SECOND = 24.0

_MISSING_PXR = "USD export needs usd-core: pip install 'jaxfilm[usd]'"


@dataclasses.dataclass(frozen=True)
class UsdExport:
    """What :func:`export_usd` wrote: the file, and the frame index, step and time code of
    every frame in it (``time_codes`` is None for a one-frame stage, which has no time
    samples)."""

    path: pathlib.Path
    frames: tuple[int, ...]
    steps: tuple[int, ...]
    time_codes: tuple[int, ...] | None


def texture_coordinates(rest, rest_vertices) -> np.ndarray:
    """(L, 2) texture coordinates in [0, 1] of points at rest positions ``rest`` (L, 3):
    projected onto the two axes along which the rest mesh ``rest_vertices`` (V, 3) extends
    most (in x, y, z order, so the plate gets u = x, v = y), each normalised by the mesh's
    bounding box. A vertex's copies share its rest position, so they share its coordinates."""
    lo, hi = rest_vertices.min(axis=0), rest_vertices.max(axis=0)
    size = hi - lo
    axes = np.sort(np.argsort(-size, kind="stable")[:2])
    span = np.where(size[axes] > 0, size[axes], 1.0)
    st = (np.asarray(rest, float)[:, axes] - lo[axes]) / span
    return np.clip(np.where(size[axes] > 0, st, 0.5), 0.0, 1.0)


def _pxr():
    """The pxr modules this writer uses; a clear error when usd-core is not installed."""
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt
    except ImportError:
        raise JaxfilmError(_MISSING_PXR) from None
    return Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt


@dataclasses.dataclass
class _FilmSample:
    """The film's arrays at one frame (L live slots, K remaining faces)."""

    points: np.ndarray       # (L, 3) f4
    counts: np.ndarray       # (K,) i4, all 3
    indices: np.ndarray      # (3K,) i4
    extent: np.ndarray       # (2, 3) f4
    primvars: dict           # name -> (L, ...) array


def _film_sample(frame: Frame) -> _FilmSample:
    g = frame.geometry
    faces = frame.faces[~frame.removed]
    rest = g.vertices[frame.vertex]
    rust, dust = frame.stains.get("rust"), frame.stains.get("dust")
    L = frame.positions.shape[0]
    colour, rough = appearance(frame.separated, rust, dust)
    pv = {"displayColor": linear_rgb(colour),
          "st": texture_coordinates(rest, g.vertices),
          "rust": np.zeros(L) if rust is None else rust,
          "dust": np.zeros(L) if dust is None else dust,
          "roughness": rough,
          "normals": frame.normals(),
          "restPosition": rest}
    pts = np.ascontiguousarray(frame.positions, np.float32)
    return _FilmSample(pts, np.full(len(faces), 3, np.int32),
                       np.ascontiguousarray(faces.ravel(), np.int32),
                       np.stack([pts.min(axis=0), pts.max(axis=0)]), pv)


def _check_out(out: pathlib.Path, overwrite: bool) -> None:
    if out.suffix.lower() not in USD_SUFFIXES:
        raise JaxfilmError(f"{out}: not a USD file name; use {', '.join(USD_SUFFIXES)}")
    if out.is_dir():
        raise JaxfilmError(f"{out}: is a directory")
    if out.exists() and not overwrite:
        raise JaxfilmError(f"{out}: already exists; pass overwrite=True (CLI: --overwrite) to "
                           "replace it")
    if not out.parent.is_dir():
        raise JaxfilmError(f"{out}: no such folder {out.parent}")


def export_usd(trajectory, out, *, frame: int | None = None,
               overwrite: bool = False) -> UsdExport:
    """Write a trajectory (a path, or an open :class:`jaxfilm.io.Trajectory`: anything
    with ``len``, ``frame(i)``, ``geometry`` and ``path``, which is left open) as a USD
    stage (layout in the module docstring): every saved frame as a time sample, or with
    ``frame`` (an index, negative counts from the end) that frame alone as default values, with
    no time samples. The format follows ``out``'s suffix (:data:`USD_SUFFIXES`). An existing
    ``out`` is refused unless ``overwrite``; the file appears complete or not at all (it is
    written beside ``out`` and moved into place). Raises :class:`jaxfilm.errors.JaxfilmError`
    when usd-core is not installed, and :class:`jaxfilm.io.TrajectoryError` for a bad
    trajectory."""
    out = pathlib.Path(out)
    _check_out(out, overwrite)
    pxr = _pxr()
    own = not hasattr(trajectory, "frame")
    t = open_trajectory(trajectory) if own else trajectory
    try:
        if frame is None:
            stage, idx, steps = _build_stage(pxr, t, range(len(t)), timed=True)
        else:
            t.frame(frame)                      # an index out of range fails before any work
            stage, idx, steps = _build_stage(pxr, t, [frame], timed=False)
    finally:
        if own:
            t.close()
    _save(pxr, stage, out)
    return UsdExport(out, idx, steps, idx if frame is None else None)


def _save(pxr, stage, out: pathlib.Path) -> None:
    """Export the root layer beside ``out`` under a name of the same suffix (which picks the
    format), then move it into place."""
    Tf = pxr[2]
    tmp = out.with_name(f".{out.stem}.jaxfilm-tmp{out.suffix}")
    try:
        ok = stage.GetRootLayer().Export(str(tmp))
        if not ok:
            raise OSError("USD could not write it")
        os.replace(tmp, out)
    except (OSError, Tf.ErrorException) as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise JaxfilmError(f"{out}: cannot write it ({' '.join(why.split())})") from None


# long (~80 lines): one USD stage written prim by prim (stage metadata, film mesh with its
# primvars and time samples, substrate, materials and bindings), in the order USD needs
def _build_stage(pxr, t: Trajectory, indices, timed: bool):
    """The stage of frames ``indices`` of ``t`` (read one at a time), and the frame indices
    and steps written."""
    Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt = pxr
    from .. import __version__

    g = t.geometry
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, meters_per_unit(g.unit))
    stage.SetTimeCodesPerSecond(TIME_CODES_PER_SECOND)
    stage.SetFramesPerSecond(TIME_CODES_PER_SECOND)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())

    paint, metal = _materials(pxr, stage)
    film = UsdGeom.Mesh.Define(stage, "/World/Film")
    film.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    film.CreateDoubleSidedAttr(True)   # curled flakes show their back
    film.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    api = UsdGeom.PrimvarsAPI(film)
    V = Sdf.ValueTypeNames
    vertex = UsdGeom.Tokens.vertex
    pv = {"displayColor": (film.CreateDisplayColorPrimvar(vertex), Vt.Vec3fArray),
          "st": (api.CreatePrimvar("st", V.TexCoord2fArray, vertex), Vt.Vec2fArray),
          "rust": (api.CreatePrimvar("rust", V.FloatArray, vertex), Vt.FloatArray),
          "dust": (api.CreatePrimvar("dust", V.FloatArray, vertex), Vt.FloatArray),
          "roughness": (api.CreatePrimvar("roughness", V.FloatArray, vertex), Vt.FloatArray),
          "normals": (api.CreatePrimvar("normals", V.Normal3fArray, vertex), Vt.Vec3fArray),
          "restPosition": (api.CreatePrimvar("restPosition", V.Point3fArray, vertex),
                           Vt.Vec3fArray)}
    attrs = (film.CreatePointsAttr(), film.CreateFaceVertexCountsAttr(),
             film.CreateFaceVertexIndicesAttr(), film.CreateExtentAttr())
    step = film.GetPrim().CreateAttribute("jaxfilm:step", V.Int)
    step.SetDocumentation("simulation step of the frame (time code = frame index)")
    time_ = film.GetPrim().CreateAttribute("jaxfilm:time", V.Double)
    time_.SetDocumentation("simulated time of the frame (step * dt)")
    written, steps = [], []
    for i in indices:
        f = t.frame(i)
        written.append(f.index)
        steps.append(f.step)
        s = _film_sample(f)
        tc = Usd.TimeCode(f.index) if timed else Usd.TimeCode.Default()
        for a, v, kind in zip(attrs, (s.points, s.counts, s.indices, s.extent),
                              (Vt.Vec3fArray, Vt.IntArray, Vt.IntArray, Vt.Vec3fArray)):
            a.Set(kind.FromNumpy(v), tc)
        for name, (primvar, kind) in pv.items():
            primvar.Set(kind.FromNumpy(np.ascontiguousarray(s.primvars[name], np.float32)), tc)
        step.Set(int(f.step), tc)
        time_.Set(float(f.time), tc)
    UsdShade.MaterialBindingAPI.Apply(film.GetPrim()).Bind(paint)
    if timed:
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(len(written) - 1)
    layer = stage.GetRootLayer()
    layer.documentation = (f"jaxfilm {__version__} export of {t.path.name}: "
                           + ("time code = saved frame index; the step is /World/Film's "
                              "jaxfilm:step" if timed else
                              f"frame {written[0]} (step {steps[0]}) alone"))
    layer.customLayerData = {"jaxfilm": {
        "version": __version__, "trajectory": t.path.name, "mesh": g.name, "unit": g.unit,
        "frames": Vt.IntArray(written), "steps": Vt.IntArray(steps),
        "timeCode": "frame index" if timed else "none (one frame, default values)"}}

    sub = UsdGeom.Mesh.Define(stage, "/World/Substrate")
    pts = np.ascontiguousarray(inset_points(g.vertices, g.vertex_normals,
                                            float(g.edge_length.mean())), np.float32)
    sub.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    sub.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    sub.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
    sub.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(g.faces), 3, np.int32)))
    sub.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(
        np.ascontiguousarray(g.faces.ravel(), np.int32)))
    sub.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([pts.min(axis=0), pts.max(axis=0)])))
    sapi = UsdGeom.PrimvarsAPI(sub)
    sapi.CreatePrimvar("normals", V.Normal3fArray, vertex).Set(Vt.Vec3fArray.FromNumpy(
        np.ascontiguousarray(vertex_normals(g.vertices, g.faces, g.vertex_normals),
                             np.float32)))
    sapi.CreatePrimvar("st", V.TexCoord2fArray, vertex).Set(Vt.Vec2fArray.FromNumpy(
        np.ascontiguousarray(texture_coordinates(g.vertices, g.vertices), np.float32)))
    UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(metal)
    return stage, tuple(written), tuple(steps)


def _materials(pxr, stage):
    """The film's material (UsdPreviewSurface whose diffuseColor and roughness read the
    ``displayColor`` and ``roughness`` primvars) and the substrate's grey metal."""
    Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, Vt = pxr
    V = Sdf.ValueTypeNames
    UsdGeom.Scope.Define(stage, "/World/Looks")

    def surface(path):
        mat = UsdShade.Material.Define(stage, path)
        sh = UsdShade.Shader.Define(stage, f"{path}/Surface")
        sh.CreateIdAttr("UsdPreviewSurface")
        mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
        return mat, sh

    def reader(path, kind, varname, fallback):
        sh = UsdShade.Shader.Define(stage, path)
        sh.CreateIdAttr(f"UsdPrimvarReader_{kind}")
        sh.CreateInput("varname", V.String).Set(varname)
        sh.CreateInput("fallback", V.Float3 if kind == "float3" else V.Float).Set(fallback)
        return sh.CreateOutput("result", V.Float3 if kind == "float3" else V.Float)

    paint, sh = surface("/World/Looks/Paint")
    colour = reader("/World/Looks/Paint/DisplayColor", "float3", "displayColor",
                    Gf.Vec3f(*linear_rgb(PAINT).tolist()))
    rough = reader("/World/Looks/Paint/Roughness", "float", "roughness", 0.35)
    sh.CreateInput("diffuseColor", V.Color3f).ConnectToSource(colour)
    sh.CreateInput("roughness", V.Float).ConnectToSource(rough)
    sh.CreateInput("metallic", V.Float).Set(0.0)

    metal, sh = surface("/World/Looks/Metal")
    sh.CreateInput("diffuseColor", V.Color3f).Set(Gf.Vec3f(*linear_rgb(METAL).tolist()))
    sh.CreateInput("metallic", V.Float).Set(1.0)
    sh.CreateInput("roughness", V.Float).Set(0.4)
    return paint, metal
