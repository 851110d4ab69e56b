"""The film's look, in NumPy: the colours of paint, metal, rust, dust and the primer underside,
the per-vertex colour and roughness of the film's outside (:func:`appearance`, what exports and
physically based renders show), the state colours of a frame (:func:`frame_colours`) and the
sRGB transfer (:func:`linear_rgb`). The bottom of :mod:`jaxfilm.viz`; exports use it too."""

from __future__ import annotations

import numpy as np

__all__ = ["appearance", "frame_appearance", "frame_colours", "linear_rgb", "PAINT", "METAL",
           "RUST", "DUST", "UNDERSIDE", "SEPARATED_SHADE", "ATTACHED_RGBA", "SEPARATED_RGBA"]

#: state colours (:func:`frame_colours`): attached film blue, separated film sand, RGBA 0-255
ATTACHED_RGBA = (70, 110, 160, 255)
SEPARATED_RGBA = (200, 190, 160, 255)
#: film colour of the look (:func:`appearance`), RGB in [0, 1]
PAINT = np.array([0.25, 0.42, 0.62])
#: substrate colour: bare steel
METAL = np.array([0.55, 0.55, 0.58])
#: primer on the back of the film
UNDERSIDE = np.array([0.86, 0.83, 0.74])
#: rust and dust colours (as ``jaxfilm.stains.RUST`` / ``DUST``)
RUST = np.array([0.55, 0.24, 0.08])
DUST = np.array([0.36, 0.33, 0.28])
#: factor on the colour of separated film: its primer-coloured underside cannot be shown per
#: vertex, so a lifted film is drawn a little darker instead
SEPARATED_SHADE = 0.8


def appearance(separated, rust=None, dust=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex colour (L, 3) in [0, 1] and roughness (L,) of the film's outside.

    separated: (L,) bool; rust, dust: (L,) amounts or None (a run without stains). The stain
    mix is ``jaxfilm.stains.colours``' (computed here in NumPy, so export needs no JAX):
    ``r = 1 - exp(-rust)`` of the paint turns to rust, then ``0.6 (1 - exp(-dust))`` of that
    to dust; roughness ``0.35 + 0.45 r + 0.2 d (1 - r)``. Separated film is then multiplied
    by :data:`SEPARATED_SHADE`."""
    sep = np.asarray(separated, bool)
    n = sep.shape[0]
    r = 1.0 - np.exp(-np.maximum(np.zeros(n) if rust is None else np.asarray(rust, float), 0))
    d = 1.0 - np.exp(-np.maximum(np.zeros(n) if dust is None else np.asarray(dust, float), 0))
    rgb = PAINT * (1.0 - r[:, None]) + RUST * r[:, None]
    rgb = rgb * (1.0 - 0.6 * d[:, None]) + DUST * (0.6 * d[:, None])
    rgb = np.where(sep[:, None], SEPARATED_SHADE * rgb, rgb)
    roughness = 0.35 + 0.45 * r + 0.2 * d * (1.0 - r)
    return np.clip(rgb, 0.0, 1.0), np.clip(roughness, 0.0, 1.0)


def linear_rgb(rgb) -> np.ndarray:
    """Display (sRGB) colours in [0, 1], (..., 3), as linear RGB (the sRGB transfer function):
    what renderers and USD's ``displayColor`` take. :func:`appearance` and the constants are
    display colours (what jaxfilm's own pictures show)."""
    c = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)



def frame_colours(frame) -> np.ndarray:
    """(L, 4) uint8 state colours of a :class:`jaxfilm.io.Frame`'s slots: attached film blue,
    separated film sand, tinted by rust and dust when the run has stains."""
    rgba = np.where(frame.separated[:, None], SEPARATED_RGBA, ATTACHED_RGBA)
    if "rust" in frame.stains and "dust" in frame.stains:
        from ..stains import colours  # JAX, imported only for stained frames

        rgb = [np.asarray(colours(frame.stains["rust"], frame.stains["dust"],
                                  paint=np.asarray(c[:3]) / 255.0)[0])
               for c in (ATTACHED_RGBA, SEPARATED_RGBA)]
        rgba = rgba.copy()
        rgba[:, :3] = np.rint(255 * np.where(frame.separated[:, None], rgb[1], rgb[0]))
    return rgba.astype(np.uint8)


def frame_appearance(frame) -> np.ndarray:
    """(L, 3) colours in [0, 1] of the film's outside per slot of a :class:`jaxfilm.io.Frame`,
    the look that exports show: :func:`appearance` of the slots' separation and stains (paint,
    a little darker where the film has separated, rust and dust mixed in by their amounts)."""
    return appearance(frame.separated, frame.stains.get("rust"), frame.stains.get("dust"))[0]
