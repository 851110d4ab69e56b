"""CMA-ES on the hard model (jaxfilm.fit.cmaes): it lowers the loss from the start, its
batched hard model is the one jaxfilm.simulate runs, and bad arguments are named."""

import numpy as np
import pytest

import jaxfilm
from jaxfilm import fit
from jaxfilm import mesh as meshmod

NAMES = ("relief_length", "tension_growth")
STEPS = 30


def _loss(check):
    """The fit's loss from a hard_check report: squared log misfits of the seed means."""
    return sum((np.log(r["mean"] + 1e-3) - np.log(r["target"] + 1e-3)) ** 2
               for r in check.values())


@pytest.fixture(scope="module")
def problem():
    film = meshmod.scene("plate", n_faces=300, seed=0)
    # the far field starts near the bond (tension 0.9), so that a network forms by step 30 and
    # the loss responds to both parameters (at the default tension only the defects' cracks run)
    hidden = jaxfilm.Params(relief_length=0.05, tension_growth=0.004, tension=0.9)
    # made on the seeds the fits use, so the hidden parameters reach zero loss and the test
    # measures the search, not the seed noise (on a 300-face film that noise floor is about
    # half the starting loss)
    made = fit.hard_check(film, hidden, [fit.Target(STEPS, crack_density_per_edge=1.0,
                                                    separated_fraction=1.0)],
                          STEPS, range(2))
    return film, [fit.Target(STEPS, **{q: r["mean"] for (_, q), r in made.items()})]


def test_cmaes_lowers_the_hard_models_loss(problem):
    film, targets = problem
    base = jaxfilm.Params(tension=0.9)
    start = _loss(fit.hard_check(film, base, targets, STEPS, range(2)))
    seen = []
    # 16 samples is a short search: from sigma 0.5 its seeds 0, 1, 2 reached 0.14, 8e-5 and
    # 3e-7 (from 0.19); at sigma 1 seed 0 found nothing below the start
    res = fit.cmaes(film, targets, NAMES, base=base, seeds=range(2), samples=16, population=4,
                    sigma=0.5, seed=2, on_generation=lambda *a: seen.append(a))
    assert res.simulations == 16 * 2 and len(res.history) == 4 == len(seen)
    assert [s[1] for s in seen] == [8, 16, 24, 32]
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))
    # a search that finds nothing better stays at or above the start
    assert res.history[-1] < 0.7 * start, (start, res.history)
    # its batched hard model is simulate's: the best candidate's loss is what hard_check of
    # the returned parameters gives (away from the base: relief_length moved, so the initial
    # stress was settled again for it)
    assert abs(res.params.relief_length - base.relief_length) > 1e-3
    lo, hi = fit.BOUNDS["relief_length"]
    assert lo < res.params.relief_length < hi
    again = _loss(fit.hard_check(film, res.params, targets, STEPS, range(2)))
    assert res.history[-1] == pytest.approx(again, rel=1e-4, abs=1e-7)


@pytest.mark.parametrize("kw, message", [
    ({"population": 1}, "population must be at least 2"),
    ({"samples": 2, "population": 4}, "at most samples"),
    ({"sigma": 0.0}, "sigma must be a positive number"),
    ({"sigma": float("nan")}, "sigma must be a positive number"),
    ({"seed": -1}, "seed must be a non-negative integer"),
    ({"samples": 0}, "samples must be a positive integer"),
    ({"names": ("wobble",)}, "cannot fit"),
    ({"seeds": []}, "at least one seed"),
])
def test_cmaes_refuses_bad_arguments(problem, kw, message):
    film, targets = problem
    kw = {"names": NAMES, **kw}
    with pytest.raises(fit.FitError, match=message):
        fit.cmaes(film, targets, kw.pop("names"), steps=STEPS, **kw)


def test_vmapped_and_looped_generations_agree(problem):
    """A generation run under vmap and one after another give the same losses (the same
    candidates: the same search seed)."""
    film, targets = problem
    kw = dict(seeds=range(2), samples=4, population=4, seed=3)
    vec = fit.cmaes(film, targets, NAMES, vectorize=True, **kw)
    loop = fit.cmaes(film, targets, NAMES, vectorize=False, **kw)
    assert vec.history[0] == pytest.approx(loop.history[0], rel=1e-5)
    assert vec.params.relief_length == pytest.approx(loop.params.relief_length, rel=1e-6)
