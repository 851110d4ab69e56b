"""Plots of a run (matplotlib, headless: :func:`jaxfilm.viz.render.figure`): the per-step
observables ``jaxfilm run`` writes (:func:`plot_run`) and the per-frame analysis of a trajectory
``jaxfilm analyze --plot`` writes (:func:`plot_analysis`)."""

from __future__ import annotations

import numpy as np

from ..observables import LABELS

from .render import figure

__all__ = ["plot_run", "plot_analysis"]


def plot_run(observables, path) -> None:
    """The per-step area fractions and crack density of a run (``Result.observables``: step,
    separated_fraction, flaked_fraction, crack_density_per_edge, each (steps,)) as a PNG at
    ``path``; what ``jaxfilm run`` writes beside its summary."""
    obs = observables
    fig = figure(figsize=(10, 3.6))
    ax = fig.subplots(1, 2)
    ax[0].plot(obs["step"], obs["separated_fraction"], label="separated")
    ax[0].plot(obs["step"], obs["flaked_fraction"], label="flaked")
    ax[0].set_xlabel("step")
    ax[0].set_ylabel("area fraction")
    ax[0].legend()
    ax[1].plot(obs["step"], obs["crack_density_per_edge"], color="C3")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel(LABELS["crack_density_per_edge"])
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def plot_analysis(trajectory, rows: list[dict], path=None):
    """The observables over time: per-step crack density and area fractions, and the
    per-frame fragments, junctions and peel height of ``rows`` (from
    :func:`jaxfilm.analysis.analyze`); a matplotlib Figure, written as PNG to ``path`` when
    given."""
    ps = trajectory.per_step
    t = {k: np.array([r[k] for r in rows]) for k in rows[0]} if rows else {}
    fig = figure(figsize=(10, 7))
    ax = fig.subplots(2, 2)
    ax[0, 0].plot(ps["step"], ps["crack_density_per_edge"], color="C3")
    ax[0, 0].set_ylabel(LABELS["crack_density_per_edge"])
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
