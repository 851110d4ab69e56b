"""Make jaxfilm/data/plate_cracks.png (jaxfilm.fit.photo.EXAMPLE): a top-down crack map of a
hard-model run, the example photo of `jaxfilm fit --photo` (docs/getting-started.md, "A photo
as a target").

The run: the 1,500-face plate (1 m square, scene seed 0), fracture only, hidden parameters
relief_length = 0.12, tension_growth = 0.004, adhesion_decay = 0.0001 (little flaking; all
else default), seed 7, step 600. Every torn
edge beside remaining film is drawn as a 2-pixel black line on white, one pixel per 2.5 mm
(400 x 400 pixels: pass --pixel-size 0.0025). Prints the run's crack spacing (2 / crack
density, metres), which the image's measured spacing should match.

    python fitting/make_crack_photo.py [OUT.png]
"""

import pathlib
import sys

import numpy as np

import jaxfilm
from jaxfilm import mesh as meshmod
from jaxfilm.io import Frame
from jaxfilm.recording import film_geometry

FACES, SCENE_SEED, STEPS, SEED = 1500, 0, 600, 7
HIDDEN = {"relief_length": 0.12, "tension_growth": 0.004, "adhesion_decay": 0.0001}
PIXEL = 0.0025  # metres per pixel


def crack_map(frame, pixel=PIXEL, size=1.0, width=2):
    """(N, N) uint8 image of the frame's torn edges beside remaining film (0: crack, 255:
    film), top-down over the square [0, size]^2 (image row 0 at y = size)."""
    import skimage.draw
    import skimage.morphology

    g = frame.geometry
    ef = np.maximum(g.edge_faces, 0)
    keep = frame.torn & g.interior & ~(frame.removed[ef[:, 0]] & frame.removed[ef[:, 1]])
    n = int(round(size / pixel))
    ink = np.zeros((n, n), bool)
    for a, b in g.edges[keep]:
        (xa, ya), (xb, yb) = g.vertices[a, :2] / pixel, g.vertices[b, :2] / pixel
        rr, cc = skimage.draw.line(int(np.clip(n - 1 - ya, 0, n - 1)), int(np.clip(xa, 0, n - 1)),
                                   int(np.clip(n - 1 - yb, 0, n - 1)), int(np.clip(xb, 0, n - 1)))
        ink[rr, cc] = True
    if width > 1:
        ink = skimage.morphology.dilation(ink, np.ones((width, width), bool))
    return np.where(ink, 0, 255).astype(np.uint8)


def main(out=None):
    import skimage.io

    out = pathlib.Path(out or pathlib.Path(__file__).resolve().parents[1] / "jaxfilm" / "data"
                       / "plate_cracks.png")
    film = meshmod.scene("plate", n_faces=FACES, seed=SCENE_SEED)
    shots = {}
    r = jaxfilm.simulate(film, jaxfilm.Params(**HIDDEN), steps=STEPS, seed=SEED, with_pbd=False,
                         save=jaxfilm.SaveAt(every=STEPS),
                         progress=jaxfilm.Progress(on_chunk=lambda s, st: shots.__setitem__(s, st)))
    frame = Frame.from_state(film_geometry(film.vertices, film.faces), shots[STEPS])
    skimage.io.imsave(out, crack_map(frame), check_contrast=False)
    d = float(r.observables["crack_density"][STEPS - 1])
    print(f"wrote {out}: crack spacing of the run {2 / d:.4f} m, flaked "
          f"{float(r.observables['flaked_fraction'][STEPS - 1]):.3f}")


if __name__ == "__main__":
    main(*sys.argv[1:])
