"""Pictures of a film: its look (:mod:`~jaxfilm.viz.look`: colours shared with the exports), a
matplotlib preview (:mod:`~jaxfilm.viz.render`), plots of a run (:mod:`~jaxfilm.viz.plots`)
and physically based renders with Mitsuba 3 (:mod:`~jaxfilm.viz.pbr`, imported on use)."""

from .look import appearance, frame_appearance, frame_colours, linear_rgb
from .plots import plot_analysis, plot_run
from .render import figure, render_frame, render_mesh, render_result, render_state

__all__ = ["appearance", "frame_appearance", "frame_colours", "linear_rgb", "plot_analysis",
           "plot_run", "figure", "render_frame", "render_mesh", "render_result", "render_state"]
