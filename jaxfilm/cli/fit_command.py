"""``jaxfilm fit``: a fitting request from a file and the options, fitted, reported and written."""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from ..errors import JaxfilmError
from ..units import check_unit
from .options import apply_threads, check_faces

__all__ = ["fit_command"]


def fit_command(args: argparse.Namespace) -> int:
    """``jaxfilm fit``: the request (a file and/or the options), the fit, its report and the
    fitted parameters as TOML (``--out``)."""
    n_threads = apply_threads(args.threads)
    from .. import fit
    from ..fit import distributed

    # checked before anything else, so that every process of a bad run stops at once
    across = distributed.settings(args.coordinator, args.num_processes, args.process_id)

    req, m = _request(args, fit)
    if args.out and pathlib.Path(args.out).exists() and not args.overwrite:
        raise JaxfilmError(f"{args.out} exists; pass --overwrite to replace it")
    if across is not None:
        distributed.initialize(**across)
    # across processes every one fits the same parameters; process 0 alone prints and writes
    say = print if distributed.is_main() else (lambda *a, **k: None)
    film = fit.request_film(req)
    if args.unit:
        film = dataclasses.replace(film, unit=check_unit(args.unit))
    where = "" if across is None else (f", process {across['process_id']} of "
                                       f"{across['num_processes']}")
    say(f"jaxfilm fit: {fit.describe_film(req)}, {film.n_faces} faces (lengths in "
        f"{film.unit}), fitting {', '.join(req['names'])} ({n_threads} CPU "
        f"thread{'s' if n_threads > 1 else ''}{where})")
    if args.photo:
        say(f"photo {args.photo}: {m.shape[1]} x {m.shape[0]} pixels of {m.pixel_size:g} "
            f"{film.unit}, {m.cells} cells, junctions T {m.T} Y {m.Y} X {m.X}")
    if req["shown"]:
        say(f"hard-only targets ({', '.join(q for t in req['shown'] for q in t.values())}) "
            "are fitted by --method cmaes; the gradient fit shows them in the check only")
    result, kind = _fit(fit, film, req, across, args.quiet)
    if not distributed.is_main():
        return 0
    _report(result, req, film, kind, say)
    _print_identifiability(result.identifiability)
    if args.out:
        import tomli_w

        pathlib.Path(args.out).write_text(tomli_w.dumps(result.params.to_dict()))
        print(f"wrote {args.out} (use it with jaxfilm run --params)")
    return 0


def _request(args, fit):
    """The fitting request of a file (``--request``) and the options, checked: (request dict
    as :func:`jaxfilm.fit.load_request` gives, the photo's measures or None)."""
    m = None
    if args.request:
        req = fit.load_request(args.request)
        if args.method is not None and args.method != req["method"]:
            req["method"] = args.method
            if args.method == "cmaes" and req["shown"]:  # what the gradient could only show
                req["targets"] += req["shown"]
                req["shown"] = []
            elif args.method == "gradient":
                fit.refuse_hard_only(req["targets"], "the gradient fit")
    else:
        vals = {q: getattr(args, q, None) for q in fit.QUANTITIES}
        vals["crack_density_per_edge"] = args.crack_density
        step = args.step or args.steps
        req = {"scene": "plate", "steps": args.steps, "seeds": 2, "iterations": 8,
               "solver": "adam",
               "names": fit.default_names(), "method": args.method or "gradient",
               "population": 8, "targets": [], "shown": []}
        if any(v is not None for v in vals.values()):
            req["targets"].append(fit.Target(step, **vals))
        if req["method"] == "gradient":
            fit.refuse_hard_only(req["targets"], "the gradient fit")
    if args.photo:
        fitted, shown, m = fit.photo_targets(args.photo, args.pixel_size,
                                             args.photo_step or req["steps"] or args.steps,
                                             req["method"], args.photo_cracks,
                                             args.photo_border)
        req["targets"] += fitted
        req["shown"] += shown
    elif args.pixel_size is not None or args.photo_step is not None:
        raise JaxfilmError("--pixel-size and --photo-step go with --photo CRACKS.png")
    if not req["targets"]:
        raise JaxfilmError("give a target: a request file, a target option (e.g. "
                           "--crack-spacing) or --photo")
    if args.mesh and args.scene:
        raise JaxfilmError("give either --mesh FILE or --scene, not both")
    if args.mesh or args.scene:  # the command line's film replaces the request's
        for k in fit.FILM_KEYS:
            req.pop(k, None)
        req["mesh" if args.mesh else "scene"] = args.mesh or args.scene
    for key, value in (("faces", args.faces), ("remesh", args.remesh),
                       ("scene_seed", args.scene_seed)):
        if value is not None:
            req[key] = value
    check_faces(req.get("faces"), "--faces")
    check_faces(req.get("remesh"), "--remesh")
    req.update(fit.check_film({k: req.get(k) for k in fit.FILM_KEYS}))
    if args.fit:
        req["names"] = tuple(n.strip() for n in args.fit.split(","))
    if args.solver is not None:
        req["solver"] = args.solver
    for key in ("seeds", "iterations", "population"):
        if getattr(args, key) is not None:
            req[key] = getattr(args, key)
    for key in ("seeds", "iterations", "population"):
        v = req[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise JaxfilmError(f"--{key} must be at least 1, got {v!r}")
    if req["steps"] is not None and (not isinstance(req["steps"], int) or req["steps"] < 1):
        raise JaxfilmError(f"--steps must be at least 1, got {req['steps']!r}")
    return req, m


def _fit(fit, film, req, across, quiet):
    """Fit the request by its method: (FitResult, what its simulations were)."""
    if req["method"] == "cmaes":
        res = fit.cmaes(film, req["targets"], req["names"], steps=req["steps"],
                        seeds=range(req["seeds"]),
                        samples=req["iterations"] * req["population"],
                        population=req["population"])
        steps = req["steps"] or max(t.step for t in req["targets"])
        result = fit.FitResult(res.params, res.history, res.simulations, res.seconds,
                               fit.hard_check(film, res.params, req["targets"], steps,
                                              range(100, 104)))
        kind = "hard-model simulations, CMA-ES"
    else:
        result = fit.fit(film, req["targets"], req["names"], steps=req["steps"],
                         seeds=range(req["seeds"]), iterations=req["iterations"],
                         solver=req["solver"], progress=not quiet, shown=req["shown"])
        kind = "relaxed simulations"
    return result, kind


def _report(result, req, film, kind, say):
    """The fitted parameters and the hard check against the targets."""
    say(f"fitted in {result.seconds:.1f} s ({result.simulations} {kind})")
    for name in req["names"]:
        say(f"  {name} = {getattr(result.params, name):.6g}")
    say("hard model on fresh seeds (mean +- std) against the targets:")
    for (step, q), row in result.check.items():
        u = {"crack_spacing": f" {film.unit}", "peel_height": f" {film.unit}",
             "cell_area": f" {film.unit}^2"}.get(q, "")
        say(f"  step {step:5d} {q:24s} target {row['target']:.4g}{u}  achieved "
            f"{row['mean']:.4g}{u} +- {row['std']:.2g}{u}  ({100 * row['relative_error']:.1f} "
            "% off)")
    from ..fit import seeds_needed

    for (step, q), n in seeds_needed(result.check).items():
        if n <= req["seeds"]:
            continue
        row = result.check[(step, q)]
        spread = row["std"] / max(abs(row["target"]), 1e-12)
        say(f"  step {step:5d} {q}: one seed scatters +-{100 * spread:.0f} %, so the mean of "
            f"{req['seeds']} fit seeds is known to +-{100 * spread / req['seeds'] ** 0.5:.0f} "
            f"% only (above 10 %): fit with seeds >= {n}")


def _print_identifiability(ident) -> None:
    """What the targets determine (:func:`jaxfilm.fit.identifiability`), a line per parameter
    and one per pair that trades off."""
    if ident is None:
        return
    import numpy as np

    names = ident["names"]
    print("what the targets determine (linearised at the fit, seed noise from the check):")
    for name, sd, sens in zip(names, ident["relative_std"], ident["sensitivity"]):
        how = "not determined" if not np.isfinite(sd) else f"+- {100 * sd:.0f} %"
        print(f"  {name:24s} {how:16s} (sensitivity {sens:.3g})")
    corr = ident["correlation"]
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > 0.9:
                print(f"  {names[i]} and {names[j]} trade off (correlation {corr[i, j]:+.2f}): "
                      "the targets fix a combination of them")
