"""Rust streaks and dust (the paper's section 3.3) and their vertex colours.

Both live per vertex slot and are carried to vertex copies when cracks split a vertex.

* Rust: crack valleys — separated vertices on torn edges that are lower along gravity than all
  their neighbours — emit ``rust_rate`` per unit time once their edge has torn. Each step a
  fraction ``rust_flow`` of a vertex's rust runs along film edges to its *lower* neighbours only,
  shared in proportion to the height drop; ``rust_fade`` removes a fraction per unit time.
* Dust: deposited at ``dust_rate`` per unit time, less with height (``dust_height``, e-folding
  height in mean edge lengths), less on faces turned toward gravity (overhangs get none), more in
  concave creases and less on convex ridges (``dust_crease``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .core.types import StainParams
from .pbd.cpu import dot3
from .topology import next_half_edge

__all__ = ["StainParams", "rust_step", "rust_flow_links", "dust_rate", "colours"]

RUST = np.array([0.55, 0.24, 0.08])
DUST = np.array([0.36, 0.33, 0.28])


def make_params(gravity=(0.0, 0.0, -1.0), rust_rate=0.05, rust_flow=0.3, rust_fade=0.0,
                dust_rate=0.0005, dust_height=20.0, dust_crease=1.0,
                dtype=jnp.float32) -> StainParams:
    """Checked :class:`jaxfilm.core.types.StainParams` (gravity normalised), in ``dtype``."""
    g = np.asarray(gravity, np.float64)
    if g.shape != (3,) or not np.isfinite(g).all() or np.linalg.norm(g) == 0:
        raise ValueError(f"gravity must be a finite non-zero 3-vector, got {gravity!r}")
    for name, v, lo, hi in (("rust_rate", rust_rate, 0, 1e6), ("rust_flow", rust_flow, 0, 1),
                            ("rust_fade", rust_fade, 0, 1), ("dust_rate", dust_rate, 0, 1e6),
                            ("dust_height", dust_height, 1e-9, 1e9),
                            ("dust_crease", dust_crease, 0, 1e3)):
        if not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} = {v!r} is out of range [{lo}, {hi}]")
    f = lambda a: jnp.asarray(a, dtype)  # noqa: E731
    return StainParams(f(g / np.linalg.norm(g)), f(rust_rate), f(rust_flow), f(rust_fade),
                       f(dust_rate), f(dust_height), f(dust_crease))


def _links(faces, alive):
    """Directed vertex-to-vertex links along the edges of alive faces: (src, dst, on) (2H,)."""
    flat = faces.reshape(-1)
    h = jnp.arange(flat.shape[0])
    src = jnp.concatenate([flat, flat[next_half_edge(h)]])
    dst = jnp.concatenate([flat[next_half_edge(h)], flat])
    on = jnp.concatenate([alive[h // 3], alive[h // 3]])
    return src, dst, on


def rust_flow_links(x, faces, alive, rust, sp: StainParams, ell):
    """Rust moved along each directed link this step: (src, dst, amount) with amount >= 0 only
    where dst is strictly lower than src (never uphill)."""
    height = -(x @ sp.gravity)
    src, dst, on = _links(faces, alive)
    drop = jnp.where(on, jnp.maximum(height[src] - height[dst], 0.0), 0.0) / ell
    total = jax.ops.segment_sum(drop, src, x.shape[0])
    share = jnp.where(drop > 0, drop / jnp.where(total[src] > 0, total[src], 1.0), 0.0)
    return src, dst, sp.rust_flow * rust[src] * share


def rust_step(x, faces, alive, torn_he, separated, rust, sp: StainParams, ell, dt):
    """One step of rust: sources at crack valleys, flow downhill, fade."""
    S = x.shape[0]
    height = -(x @ sp.gravity)
    flat = faces.reshape(-1)
    h = jnp.arange(flat.shape[0])
    alive_he = alive[h // 3]
    # on a crack: an endpoint of a torn half-edge of an alive face
    on_crack = jnp.zeros(S, bool).at[flat].max(torn_he & alive_he).at[
        flat[next_half_edge(h)]].max(torn_he & alive_he)
    src, dst, on = _links(faces, alive)
    higher_nb = jnp.where(on & (height[dst] < height[src]), 1, 0)
    lowest = jax.ops.segment_sum(higher_nb, src, S) == 0     # no lower neighbour
    source = on_crack & separated & lowest
    rust = rust + sp.rust_rate * dt * source
    s, d, amount = rust_flow_links(x, faces, alive, rust, sp, ell)
    rust = rust - jax.ops.segment_sum(amount, s, S) + jax.ops.segment_sum(amount, d, S)
    return jnp.maximum(rust * (1.0 - sp.rust_fade * dt), 0.0)


def dust_rate(x, faces, alive, sp: StainParams, ell):
    """Per-vertex dust deposition rate: height, facing and crease factors (docs/model.md)."""
    S = x.shape[0]
    p = x[faces]
    fn = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]) * alive[:, None]
    flat = faces.reshape(-1)
    vn = jnp.zeros((S, 3), x.dtype).at[flat].add(jnp.repeat(fn, 3, axis=0))
    n2 = dot3(vn, vn)
    ok = n2 > 0
    vn = vn / jnp.sqrt(jnp.where(ok, n2, 1.0))[:, None]
    up = -sp.gravity
    facing = jnp.maximum(vn @ up, 0.0)                        # overhangs (facing down) get none
    height = x @ up
    h0 = jnp.min(jnp.where(ok, height, jnp.inf))
    height_factor = jnp.exp(-(height - h0) / (sp.dust_height * ell))
    # umbrella Laplacian along the normal: > 0 in concave creases, < 0 on convex ridges
    src, dst, on = _links(faces, alive)
    cnt = jax.ops.segment_sum(on.astype(x.dtype), src, S)
    mean = jax.ops.segment_sum(x[dst] * on[:, None], src, S) / jnp.maximum(cnt, 1.0)[:, None]
    concavity = dot3(mean - x, vn) / ell
    crease = jnp.exp(jnp.clip(sp.dust_crease * concavity, -10.0, 10.0))
    return jnp.where(ok, sp.dust_rate * height_factor * facing * crease, 0.0)


def colours(rust, dust, paint=(0.25, 0.42, 0.62)):
    """Vertex colours (S, 3) in [0, 1] and roughness (S,) from rust and dust amounts."""
    r = 1.0 - jnp.exp(-jnp.maximum(rust, 0.0))
    d = 1.0 - jnp.exp(-jnp.maximum(dust, 0.0))
    rgb = jnp.asarray(paint) * (1.0 - r[:, None]) + jnp.asarray(RUST) * r[:, None]
    rgb = rgb * (1.0 - 0.6 * d[:, None]) + jnp.asarray(DUST) * (0.6 * d[:, None])
    roughness = 0.35 + 0.45 * r + 0.2 * d * (1.0 - r)
    return jnp.clip(rgb, 0.0, 1.0), jnp.clip(roughness, 0.0, 1.0)

