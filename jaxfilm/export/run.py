"""The files a finished run leaves in its output folder (``jaxfilm run``'s summary JSON, plot,
final PLY and picture: :func:`write_run_outputs`), and the refusal to write them over another
run's (:func:`check_outputs`)."""

from __future__ import annotations

import json
import pathlib

from ..errors import JaxfilmError

__all__ = ["OUTPUTS", "check_outputs", "write_output", "remove_partial", "write_run_outputs"]


#: the files :func:`write_run_outputs` writes into a run's output folder
OUTPUTS = ("jaxfilm_run.json", "jaxfilm_run.png", "jaxfilm_run_final.ply",
           "jaxfilm_run_final_render.png")


def check_outputs(out: pathlib.Path, overwrite: bool, resume=None) -> None:
    """Refuse to write the run's summary files over an earlier run's (unless ``overwrite``);
    a resumed run may replace those its own trajectory's earlier run wrote."""
    if out.exists() and not out.is_dir():
        raise JaxfilmError(f"--out {out}: is a file, not a folder")
    there = [out / n for n in OUTPUTS if (out / n).exists()]
    if not there or overwrite:
        return
    if resume is not None:
        try:
            recorded = json.loads((out / OUTPUTS[0]).read_text()).get("trajectory")
        except (OSError, ValueError, AttributeError):
            recorded = None
        if recorded:
            rec = pathlib.Path(recorded)
            for cand in (rec, out / rec.name):
                try:
                    if cand.exists() and cand.samefile(resume):
                        return
                except OSError:
                    pass
    raise JaxfilmError(f"{out} already holds the outputs of another run "
                       f"({', '.join(p.name for p in there)}); pass --overwrite to replace "
                       "them, or choose another --out folder")


def remove_partial(path):
    """Remove a file a command left half-written, if it can (not on a read-only disk)."""
    try:
        pathlib.Path(path).unlink(missing_ok=True)
    except OSError:
        pass


def write_output(path, write):
    """Run ``write(path)``; a file it leaves half-written (disk full, ...) is removed."""
    try:
        write(path)
    except OSError as exc:
        remove_partial(path)
        raise JaxfilmError(f"{path}: cannot write it ({exc.strerror or exc})") from None


def write_run_outputs(out: pathlib.Path, result, film, seed: int, params, summary: dict) -> list:
    """Write what ``jaxfilm run`` leaves in ``out`` (:data:`OUTPUTS`): the JSON record (mesh,
    seed, parameters, ``summary``, the trajectory and every observable), the plot of the
    observables (:func:`jaxfilm.viz.plot_run`), the final film as a PLY
    (:func:`jaxfilm.export.export_result`) and its picture (:func:`jaxfilm.viz.render_result`).
    A file left half-written is removed (:func:`write_output`). Returns the paths written, the
    trajectory last."""
    import numpy as np

    from ..viz import plot_run, render_result
    from .mesh import export_result

    obs = result.observables
    stem = out / "jaxfilm_run"
    record = {"mesh": film.name, "seed": seed, "params": params.to_dict(), "summary": summary,
              "trajectory": result.trajectory,
              "observables": {k: np.asarray(v).tolist() for k, v in obs.items()}}

    def write_json(path):
        with open(path, "w") as fh:
            json.dump(record, fh)

    write_output(f"{stem}.json", write_json)
    write_output(f"{stem}.png", lambda p: plot_run(obs, p))
    write_output(f"{stem}_final.ply", lambda p: export_result(film, result, p))
    write_output(f"{stem}_final_render.png", lambda p: render_result(result, p))
    wrote = [f"{stem}.json", f"{stem}.png", f"{stem}_final.ply", f"{stem}_final_render.png"]
    if result.trajectory:
        wrote.append(result.trajectory)
    return wrote
