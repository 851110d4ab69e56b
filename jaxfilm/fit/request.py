"""Fitting requests (TOML or JSON files, :func:`load_request`) and the film they name
(:func:`check_film`, :func:`request_film`, :func:`describe_film`), with targets from a crack
photo (:func:`photo_targets`)."""

from __future__ import annotations

import math
import pathlib

from .. import mesh as meshmod
from .targets import (HARD_ONLY, QUANTITIES, SOLVERS, FitError, Target, check_method,
                      check_targets, default_names, positive_int, refuse_hard_only)

__all__ = ["photo_targets", "REQUEST_KEYS", "load_request", "FILM_KEYS", "check_film", "request_film", "describe_film"]


def photo_targets(path, pixel_size, step, method="gradient", cracks="auto", border="window"):
    """Targets at ``step`` from a crack image (:func:`jaxfilm.fit.photo.read`: its crack spacing,
    cell area and CV, T-junction share; ``cracks`` and ``border`` as there). Returns ``(fitted, shown, measures)``: the targets a
    fit by ``method`` follows, those it can only show in the hard check (the hard-only ones
    under the gradient method; an empty list under CMA-ES) and the
    :class:`jaxfilm.fit.photo.PhotoMeasures`."""
    from . import photo

    check_method(method)
    positive_int("photo step", step)
    m = photo.read(path, pixel_size, cracks, border)
    vals = m.values()
    if method == "cmaes":
        return [Target(step, **vals)], [], m
    hard = {q: v for q, v in vals.items() if q in HARD_ONLY}
    return ([Target(step, **{q: v for q, v in vals.items() if q not in hard})],
            [Target(step, **hard)] if hard else [], m)


REQUEST_KEYS = ("steps", "fit", "seeds", "iterations", "method", "solver", "population",
                "photo", "pixel_size", "photo_step", "photo_cracks", "photo_border", "target",
                "targets")


def load_request(path) -> dict:
    """A fitting request from TOML or JSON: the film (``scene``, ``faces``, ``scene_seed``, or
    ``mesh`` relative to the request file, and ``remesh``: :func:`check_film`), ``steps``,
    ``fit`` (names), ``seeds`` (count), ``iterations``, ``method`` (``"gradient"``, default,
    or ``"cmaes"``; ``solver``: the gradient method's ``"adam"``, default, or
    ``"levenberg_marquardt"``; ``population``: CMA-ES candidates per generation, ``iterations``
    generations), a list of ``target`` tables (``step`` plus quantities) and/or a crack image
    ``photo`` (relative to the request file) with its ``pixel_size`` (mesh units per pixel),
    ``photo_step`` (default: ``steps``), ``photo_cracks`` (auto, dark, light) and
    ``photo_border`` (window, film: what the image's border is):
    :func:`photo_targets`. Returns a dict; ``shown``: targets only the check reports."""
    import json
    import tomllib

    path = pathlib.Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise FitError(f"{path}: no such targets file") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text.decode())
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise FitError(f"{path}: cannot parse it ({exc})") from None
    unknown = sorted(set(data) - set(REQUEST_KEYS) - set(FILM_KEYS))
    if unknown:
        raise FitError(f"{path}: unknown keys {unknown}; keys: "
                       f"{', '.join(FILM_KEYS + REQUEST_KEYS[:-1])}")
    method = data.get("method", "gradient")
    check_method(method, f"{path}: ")
    solver = data.get("solver", "adam")
    if solver not in SOLVERS:
        raise FitError(f"{path}: solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    raw = data.get("target", data.get("targets")) or []
    if not raw and "photo" not in data:
        raise FitError(f"{path}: no [[target]] entries and no photo")
    try:
        targets = [Target(**t) for t in raw]
    except TypeError as exc:
        raise FitError(f"{path}: bad target ({exc}); keys: step, {', '.join(QUANTITIES)}") \
            from None
    steps = data.get("steps")
    shown = []
    if "photo" in data:
        photo_path = pathlib.Path(str(data["photo"]))
        photo_path = photo_path if photo_path.is_absolute() else path.parent / photo_path
        step = data.get("photo_step", steps)
        if step is None:
            raise FitError(f"{path}: a photo needs photo_step (or steps): the step it shows")
        fitted, shown, _ = photo_targets(photo_path, data.get("pixel_size"), step, method,
                                         data.get("photo_cracks", "auto"),
                                         data.get("photo_border", "window"))
        targets += fitted
    for t in targets:
        positive_int("target step", t.step)
    check_targets(targets, steps or max(t.step for t in targets), math.inf)
    if method == "gradient":
        refuse_hard_only(targets, f"{path}: the gradient fit")
    film = {k: data[k] for k in FILM_KEYS if k in data}
    if "mesh" in film:  # relative to the request file, so a request travels with its mesh
        film["mesh"] = str((path.parent / str(film["mesh"])).resolve()) \
            if not pathlib.Path(str(film["mesh"])).is_absolute() else str(film["mesh"])
    return {**check_film(film, where=f"{path}: "), "steps": steps,
            "names": tuple(data.get("fit", default_names())),
            "seeds": int(data.get("seeds", 2)), "iterations": int(data.get("iterations", 8)),
            "method": method, "solver": solver, "population": int(data.get("population", 8)),
            "targets": targets, "shown": shown}


FILM_KEYS = ("scene", "faces", "scene_seed", "mesh", "remesh")


def check_film(film: dict, where: str = "") -> dict:
    """The film a request names, checked: a built-in ``scene`` (default ``"plate"``) with an
    optional face count ``faces`` and generator seed ``scene_seed``, or a ``mesh`` file with an
    optional ``remesh`` face count (which also applies to a scene). Returns the keys given, and
    ``scene = "plate"`` when neither scene nor mesh is."""
    film = dict(film)
    unknown = set(film) - set(FILM_KEYS)
    if unknown:
        raise FitError(f"{where}unknown film keys {sorted(unknown)}; keys: {', '.join(FILM_KEYS)}")
    if film.get("mesh") is not None and film.get("scene") is not None:
        raise FitError(f"{where}name either a mesh file or a built-in scene, not both")
    if film.get("mesh") is not None:
        for k in ("faces", "scene_seed"):
            if film.get(k) is not None:
                raise FitError(f"{where}{k} sets a built-in scene; a mesh file takes remesh")
    else:
        film["scene"] = film.get("scene") or "plate"
    for k in ("faces", "remesh", "scene_seed"):
        v = film.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)
                              or v < (0 if k == "scene_seed" else 1)):
            raise FitError(f"{where}{k} must be a whole number "
                           f"{'>= 0' if k == 'scene_seed' else '>= 1'}, got {v!r}")
    return {k: v for k, v in film.items() if v is not None}


def request_film(request: dict) -> meshmod.Mesh:
    """The :class:`jaxfilm.mesh.Mesh` a request (:func:`load_request`) names."""
    film = check_film({k: request[k] for k in FILM_KEYS if request.get(k) is not None})
    if "mesh" in film:
        m = meshmod.load(film["mesh"])
    else:
        kw = {"seed": film["scene_seed"]} if "scene_seed" in film else {}
        if "faces" in film:
            kw["n_faces"] = film["faces"]
        m = meshmod.scene(film["scene"], **kw)
    return meshmod.remesh(m, film["remesh"]) if "remesh" in film else m


def describe_film(request: dict) -> str:
    """One line naming the film of a request, e.g. ``plate (12000 faces, scene seed 3)``."""
    if request.get("mesh"):
        name = pathlib.Path(request["mesh"]).name
        return name + (f" remeshed to ~{request['remesh']} faces" if request.get("remesh")
                       else "")
    extra = [f"{request['faces']} faces" if request.get("faces") else "",
             f"scene seed {request['scene_seed']}" if request.get("scene_seed") is not None
             else "", f"remeshed to ~{request['remesh']}" if request.get("remesh") else ""]
    extra = [e for e in extra if e]
    return request["scene"] + (f" ({', '.join(extra)})" if extra else "")
