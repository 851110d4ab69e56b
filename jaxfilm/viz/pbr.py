"""Physically based pictures of a trajectory frame with Mitsuba 3 (``jaxfilm render --engine
mitsuba``; the ``render`` extra: ``pip install 'jaxfilm[render]'``).

The scene, built in memory (``mi.Mesh``, no files):

* the film: the frame's remaining faces, smooth-shaded with :meth:`Frame.normals
  <jaxfilm.io.Frame.normals>`, a ``twosided`` BSDF: outside a ``principled`` paint whose
  ``base_color`` and ``roughness`` are per-vertex mesh attributes from
  :func:`jaxfilm.viz.look.appearance` (paint, darker where separated, rust and dust mixed in by
  their amounts; rust and dust roughen it), inside a pale ``principled`` primer
  (:data:`jaxfilm.viz.look.UNDERSIDE`), so curled flakes show their back;
* the substrate: the rest mesh pushed :data:`jaxfilm.viz.render.INSET` mean edges inward (as in the
  preview), a ``roughconductor`` with iron's complex index of refraction given explicitly
  (:data:`IRON_ETA`, :data:`IRON_K`: Mitsuba has no built-in iron);
* a ground plane under the object (left out when the camera looks from below), an area light
  above and to the side of the camera, and a soft constant environment;
* a perspective camera looking at the centre of the film's bounding box from elevation ``elev``
  and azimuth ``azim`` (degrees, as the preview's), far enough that the box fits.

Colours: the look's colours are display (sRGB) colours; they are decoded to linear RGB for
Mitsuba and the rendered image is encoded back to sRGB, so paint looks as in the preview.

Variants: ``llvm_ad_rgb`` (vectorised, several times faster) when it works, else
``scalar_rgb``, which works everywhere the wheel installs. Whether the LLVM one works depends
on the system's libLLVM (Dr.Jit 1.5 aborts the whole process with LLVM 15: an abort cannot be
caught), so :func:`choose_variant` first renders a small scene of the same plugins in a child
process; the answer is remembered for the life of this process only. ``DRJIT_LIBLLVM_PATH``
points Dr.Jit at another libLLVM.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import subprocess
import sys
import time

import numpy as np

from ..errors import JaxfilmError
from ..io import Frame
from .look import UNDERSIDE, appearance, linear_rgb
from .render import INSET, check_size, inset_points

__all__ = ["render_frame", "PbrImage", "choose_variant", "variant_works", "smoke_render",
           "scene_dict", "paint_bsdf", "iron_bsdf", "check_spp", "require_mitsuba", "VARIANTS",
           "IRON_ETA", "IRON_K", "DEFAULT_SPP", "MISSING"]

#: variants ``variant=`` accepts ("auto": llvm_ad_rgb when it works, else scalar_rgb)
VARIANTS = ("auto", "llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")
DEFAULT_SPP = 64
MAX_SPP = 1 << 16
#: iron's complex index of refraction at red, green, blue (about 650, 550, 450 nm), rounded
#: from measured data (n about 2.9, k about 2.9 to 3.1 across the visible range)
IRON_ETA = (2.91, 2.95, 2.58)
IRON_K = (3.08, 2.93, 2.77)
IRON_ROUGHNESS = 0.3   # Beckmann alpha of the bare metal
GROUND = (0.6, 0.6, 0.6)
PRIMER_ROUGHNESS = 0.7
MISSING = "physically based rendering needs Mitsuba 3: install jaxfilm[render] (pip install " \
          "'jaxfilm[render]')"
_WORKS: dict[str, bool] = {}   # this process's probe answers, never stored on disk


@dataclasses.dataclass(frozen=True)
class PbrImage:
    """A rendered frame: image (h, w, 3) uint8 sRGB, the variant that rendered it, the seconds
    the render took (scene build and sampling, not the variant probe) and the samples per
    pixel."""

    image: np.ndarray
    variant: str
    seconds: float
    spp: int


def require_mitsuba():
    """The ``mitsuba`` module; :class:`JaxfilmError` (install the render extra) without it."""
    try:
        import mitsuba
    except ImportError:
        raise JaxfilmError(MISSING) from None
    return mitsuba


def _direction(elev, azim) -> np.ndarray:
    e, a = math.radians(elev), math.radians(azim)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


def _mesh(mi, name, points, faces, normals, bsdf, attributes=()):
    """An in-memory ``mi.Mesh`` of points (N, 3), faces (K, 3), normals (N, 3), with per-vertex
    ``attributes`` (name, (N, c) array) and ``bsdf`` (a dict for ``mi.load_dict``)."""
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    m = mi.Mesh(name, len(points), len(faces), has_vertex_normals=True,
                has_vertex_texcoords=False, props=props)
    p = mi.traverse(m)
    floats, ints = type(p["vertex_positions"]), type(p["faces"])
    p["vertex_positions"] = floats(np.ascontiguousarray(points, np.float32).ravel())
    p["faces"] = ints(np.ascontiguousarray(faces, np.uint32).ravel())
    p["vertex_normals"] = floats(np.ascontiguousarray(normals, np.float32).ravel())
    p.update()
    for key, values in attributes:
        v = np.ascontiguousarray(values, np.float32).reshape(len(points), -1)
        m.add_attribute(key, v.shape[1], floats(v.ravel()))
    return m


def paint_bsdf() -> dict:
    """The film's BSDF: principled paint reading the ``vertex_color`` and ``vertex_roughness``
    attributes outside, principled primer inside."""
    return {"type": "twosided",
            "front": {"type": "principled",
                      "base_color": {"type": "mesh_attribute", "name": "vertex_color"},
                      "roughness": {"type": "mesh_attribute", "name": "vertex_roughness"},
                      "metallic": 0.0, "specular": 0.5},
            "back": {"type": "principled",
                     "base_color": {"type": "rgb", "value": linear_rgb(UNDERSIDE).tolist()},
                     "roughness": PRIMER_ROUGHNESS, "metallic": 0.0}}


def iron_bsdf() -> dict:
    """Rough iron: ``roughconductor`` with :data:`IRON_ETA` / :data:`IRON_K`."""
    return {"type": "twosided", "material": {
        "type": "roughconductor", "distribution": "beckmann", "alpha": IRON_ROUGHNESS,
        "eta": {"type": "rgb", "value": list(IRON_ETA)},
        "k": {"type": "rgb", "value": list(IRON_K)}}}


def scene_dict(mi, film, substrate, *, size=(800, 600), spp=DEFAULT_SPP, elev=35.0,
               azim=-60.0, seed=0) -> dict:
    """The ``mi.load_dict`` description of a scene: ``film`` is (points (N, 3), faces (K, 3),
    normals (N, 3), colours (N, 3) sRGB, roughness (N,)) or None when every face has flaked;
    ``substrate`` is (points (V, 3), faces (F, 3), normals (V, 3)) or None."""
    T = mi.ScalarTransform4f
    w, h = size
    pts = [a[0] for a in (film, substrate) if a is not None and len(a[1])]
    allp = np.concatenate(pts) if pts else np.zeros((1, 3))
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    fov = 30.0
    view = _direction(elev, azim)
    eye = centre + view * radius * 0.9 / math.sin(math.radians(fov / 2))
    up = [0, 0, 1] if abs(view[2]) < 0.999 else [0, 1, 0]
    scene = {"type": "scene",
             "integrator": {"type": "path", "max_depth": 8},
             "sensor": {"type": "perspective", "fov": fov, "fov_axis": "smaller",
                        "near_clip": radius * 0.01, "far_clip": radius * 100,
                        "to_world": T().look_at(origin=eye.tolist(), target=centre.tolist(),
                                                up=up),
                        "film": {"type": "hdrfilm", "width": int(w), "height": int(h),
                                 "rfilter": {"type": "gaussian"}},
                        "sampler": {"type": "independent", "sample_count": int(spp),
                                    "seed": int(seed)}},
             "environment": {"type": "constant", "radiance": {"type": "rgb",
                                                              "value": [0.35, 0.37, 0.42]}}}
    # the key light: a square of side 2 radius, 5 radii from the centre, above and to the left
    # of the camera, facing the centre
    light_dir = _direction(min(elev + 35.0, 75.0), azim - 50.0)
    light_at = centre + light_dir * radius * 5.0
    scene["key_light"] = {"type": "rectangle",
                          "to_world": T().look_at(origin=light_at.tolist(),
                                                  target=centre.tolist(), up=[0, 0, 1]
                                                  if abs(light_dir[2]) < 0.999 else [0, 1, 0])
                          @ T().scale([radius, radius, 1.0]),
                          "emitter": {"type": "area", "radiance": {
                              "type": "rgb", "value": [9.0, 8.7, 8.2]}}}
    if elev >= 0:
        z = float(lo[2]) - 0.002 * radius
        scene["ground"] = {"type": "rectangle",
                           "to_world": T().translate([float(centre[0]), float(centre[1]), z])
                           @ T().scale([radius * 20, radius * 20, 1.0]),
                           "bsdf": {"type": "diffuse", "reflectance": {
                               "type": "rgb", "value": list(GROUND)}}}
    if substrate is not None and len(substrate[1]):
        scene["substrate"] = _mesh(mi, "substrate", *substrate, iron_bsdf())
    if film is not None and len(film[1]):
        p, f, n, rgb, rough = film
        scene["film"] = _mesh(mi, "film", p, f, n, paint_bsdf(),
                              [("vertex_color", linear_rgb(rgb)),
                               ("vertex_roughness", np.asarray(rough)[:, None])])
    return scene


def _frame_parts(frame: Frame, inset: float):
    """The film (compacted to the slots its remaining faces use) and the substrate of a frame,
    as :func:`scene_dict` takes them."""
    g = frame.geometry
    faces = frame.faces[~frame.removed]
    film = None
    if len(faces):
        used, idx = np.unique(faces, return_inverse=True)
        rgb, rough = appearance(frame.separated, frame.stains.get("rust"),
                                frame.stains.get("dust"))
        film = (frame.positions[used], idx.reshape(-1, 3), frame.normals()[used], rgb[used],
                rough[used])
    sub = (inset_points(g.vertices, g.vertex_normals, float(g.edge_length.mean()), inset),
           g.faces, g.vertex_normals)
    return film, sub


def check_spp(spp) -> int:
    if isinstance(spp, (bool, np.bool_)) or not isinstance(spp, (int, np.integer)) \
            or not 1 <= spp <= MAX_SPP:
        raise JaxfilmError(f"samples per pixel must be a whole number in 1 .. {MAX_SPP}, got "
                           f"{spp!r}")
    return int(spp)


def smoke_render(variant: str) -> None:
    """Render a two-triangle scene of every plugin :func:`scene_dict` uses at 16 x 12 pixels
    in ``variant``: what :func:`variant_works` runs in a child process."""
    mi = require_mitsuba()
    mi.set_variant(variant)
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    film = (p, f, n, np.full((4, 3), 0.5), np.full(4, 0.4))
    mi.render(mi.load_dict(scene_dict(mi, film, (p - [0, 0, 0.05], f, n), size=(16, 12),
                                      spp=2)))


def variant_works(variant: str, timeout: float = 120.0) -> bool:
    """Whether Mitsuba renders in ``variant`` on this machine: :func:`smoke_render` in a child
    process (a failing LLVM aborts the process it runs in). Remembered for this process."""
    if variant == "scalar_rgb":
        return True
    if variant not in _WORKS:
        code = f"import jaxfilm.viz.pbr as p; p.smoke_render({variant!r})"
        here = str(pathlib.Path(__file__).resolve().parents[1])   # this jaxfilm, in the child
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [here] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
        try:
            r = subprocess.run([sys.executable, "-c", code], capture_output=True,
                               timeout=timeout, env=env)
            _WORKS[variant] = r.returncode == 0
        except (subprocess.TimeoutExpired, OSError):
            _WORKS[variant] = False
    return _WORKS[variant]


def choose_variant(variant: str = "auto") -> str:
    """The variant to render in: ``"auto"`` gives ``llvm_ad_rgb`` when :func:`variant_works`,
    else ``scalar_rgb``; a named variant that does not work here is refused."""
    if variant not in VARIANTS:
        raise JaxfilmError(f"unknown Mitsuba variant {variant!r}; use one of "
                           f"{', '.join(VARIANTS)}")
    require_mitsuba()
    if variant == "auto":
        return "llvm_ad_rgb" if variant_works("llvm_ad_rgb") else "scalar_rgb"
    if not variant_works(variant):
        raise JaxfilmError(f"Mitsuba variant {variant} does not work on this machine (a test "
                           "render failed in a child process; for llvm_ad_rgb the system's "
                           "libLLVM may be too old: set DRJIT_LIBLLVM_PATH to another, or use "
                           "scalar_rgb)")
    return variant


def render_frame(frame: Frame, path=None, *, size=(800, 600), spp: int = DEFAULT_SPP,
                 elev: float = 35.0, azim: float = -60.0, variant: str = "auto", seed: int = 0,
                 inset: float = INSET) -> PbrImage:
    """Render a trajectory frame (:class:`jaxfilm.io.Frame`; ``Frame.from_state`` makes
    one of a state) physically based (scene in the module docstring) at ``size`` (width,
    height) pixels and ``spp`` samples per pixel; write it as PNG to ``path`` if given.
    Raises :class:`jaxfilm.errors.JaxfilmError` when Mitsuba is not installed."""
    w, h = check_size(size)
    spp = check_spp(spp)
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) \
            or not 0 <= seed < 2 ** 32:
        raise JaxfilmError(f"sampler seed must be a whole number in 0 .. 2**32 - 1, got {seed!r}")
    mi = require_mitsuba()
    chosen = choose_variant(variant)
    mi.set_variant(chosen)
    t0 = time.perf_counter()
    film, sub = _frame_parts(frame, inset)
    scene = mi.load_dict(scene_dict(mi, film, sub, size=(w, h), spp=spp, elev=elev, azim=azim,
                                    seed=seed))
    img = np.array(mi.util.convert_to_bitmap(mi.render(scene)), dtype=np.uint8)[..., :3]
    seconds = time.perf_counter() - t0
    if path is not None:
        import matplotlib.image

        matplotlib.image.imsave(path, img, format="png")
    return PbrImage(img, chosen, seconds, spp)
