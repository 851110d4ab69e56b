"""Parameters of the film-ageing model (docs/model.md), with units and validated ranges.

Lengths are in units of the mesh's mean edge length, areas in units of its mean face area, so
the same parameters mean the same thing at any mesh resolution. Time is ``step * dt``; rates
are per unit time.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib

import numpy as np

from .errors import JaxfilmError


class ParameterError(JaxfilmError, ValueError):
    """A parameter is out of range, of the wrong type, or unknown."""


def _p(default, lo, hi, doc, *, lo_open=False, hi_open=False, kind=float):
    return dataclasses.field(default=default, metadata={
        "range": (lo, hi, lo_open, hi_open), "doc": doc, "kind": kind})


@dataclasses.dataclass(frozen=True)
class Params:
    """Model parameters. Every field has a documented unit and a validated range."""

    # adhesion A_v(t) = adhesion * (1 + noise_amplitude * N(x_v)) - adhesion_decay * t
    adhesion: float = _p(1.0, 0.0, 1e6, "mean adhesion a0 (force)", lo_open=True)
    adhesion_decay: float = _p(0.0005, 0.0, 1e3, "adhesion loss r_A per unit time")
    noise_amplitude: float = _p(1.5, 0.0, 100.0, "relative adhesion variation a_amp")
    noise_size: float = _p(1 / 3, 0.0, 1e3, "noise feature size, fraction of the mesh extent",
                           lo_open=True)
    noise_octaves: int = _p(3, 1, 12, "fractal octaves", kind=int)
    noise_persistence: float = _p(0.5, 0.0, 1.0, "amplitude ratio between octaves")
    noise_lacunarity: float = _p(2.0, 1.0, 16.0, "frequency ratio between octaves")
    # lift per face around a vertex: L(t) = lift + lift_rate * t
    lift: float = _p(0.15, 0.0, 1e6, "lift L per half-edge on its opposite vertex (force)")
    lift_rate: float = _p(0.0, -1e3, 1e3, "lift growth r_L per unit time")
    # tearing law: "shear_lag" (default) or "paper" (the paper-literal law, docs/model.md)
    tearing: str = dataclasses.field(default="shear_lag", metadata={
        "doc": "tearing law: shear_lag (stress field) or paper (paper-literal, v1)",
        "kind": str, "choices": ("shear_lag", "paper")})
    # shear lag: far-field stress sigma_inf(t) from `tension` at rate `tension_growth` up to
    # `tension_max`; bond B(t) from `bond` at rate `bond_decay` down to `bond_floor`
    # paper: face tension T_f(t) = (tension + tension_growth * t) * area_f / mean area *
    # relief_f, edge bond B_e(t) = max(0, bond - bond_decay * t) * 2 * len_e / mean edge length
    tension: float = _p(0.3, 0.0, 1e6, "initial tension (shear lag: far-field stress; paper: "
                        "tau0 per mean face area)")
    tension_growth: float = _p(0.003, 0.0, 1e3, "tension growth r_T per unit time (shear "
                               "lag: initial rate)")
    tension_max: float = _p(1.5, 0.0, 1e6, "shear lag: ceiling of the far-field stress")
    bond: float = _p(1.0, 0.0, 1e6, "bond strength beta0 (paper: per mean edge length)")
    bond_decay: float = _p(0.0003, 0.0, 1e3, "bond loss r_B per unit time (shear lag: initial "
                           "rate)")
    bond_floor: float = _p(0.9, 0.0, 1e6, "shear lag: the bond strength it decays to")
    relief_length: float = _p(0.07, 0.0, 10.0, "shear lag: shear-lag length l, a fraction of "
                              "the mesh's largest extent (sets the crack spacing)",
                              lo_open=True)
    bond_scatter: float = _p(0.1, 0.0, 10.0, "shear lag: relative bond variation (noise)")
    bond_noise_size: float = _p(0.05, 0.0, 1e3, "shear lag: bond noise feature size, fraction "
                                "of the mesh extent", lo_open=True)
    defect_density: float = _p(10.0, 0.0, 1e6, "shear lag: material defects per unit area "
                               "(area in units of the mesh extent squared)")
    join_bond: float = _p(0.25, 0.0, 1.0, "shear lag: bond factor of the last ligament between "
                          "a crack tip and another crack")
    stress_sweeps: float = _p(1.6, 0.0, 1000.0, "shear lag: stress relaxation sweeps per "
                              "step, per mean edge of relief length (a step runs "
                              "round(stress_sweeps x l / mean edge), at least 1; 0: none)")
    stress_round_sweeps: float = _p(0.8, 0.0, 1000.0, "shear lag: stress sweeps after each "
                                    "tearing round, per mean edge of relief length (as "
                                    "stress_sweeps)")
    defect_rate: float = _p(0.01, 0.0, 1.0, "paper: fraction of edges that are material "
                            "defects")
    defect_bond: float = _p(0.05, 0.0, 1e6, "bond strength of a defect edge")
    kappa: float = _p(2.0, 0.0, 100.0, "stress concentration at crack tips")
    tip_length: float = _p(0.028, 0.0, 10.0, "shear lag: length of crack behind a tip over "
                           "which its running direction is taken, a fraction of the mesh's "
                           "largest extent (the tip loads the edges ahead by the mode-I hoop "
                           "stress about that direction)", lo_open=True)
    rho: float = _p(1.0, 0.0, 3.0, "paper: tension relief per torn half-edge of a face "
                    "(x 1/3)")
    crack_speed: float = _p(0.028, 0.0, 1.0, "shear lag: how far a crack tip runs per unit "
                            "time, a fraction of the mesh's largest extent (tearing rounds per "
                            "step: crack_speed dt / mean edge, rounded, at least 1)",
                            lo_open=True)
    cascade_iterations: int = _p(1, 1, 1000, "paper: tearing rounds per step", kind=int)
    region_flaking: bool = dataclasses.field(default=True, metadata={
        "doc": "remove whole separated fragments cut loose by cracks", "kind": bool})
    flake_delay: float = _p(200.0, 0.0, 1e6, "time a piece cut loose by cracks (region "
                            "flaking) holds on, curling, before it falls (steps: flake_delay / "
                            "dt, rounded)")
    # bend simulation
    phi0: float = _p(0.8 * math.pi, 0.0, 2 * math.pi, "target dihedral angle (rad); < pi "
                     "curls away from the metal", lo_open=True, hi_open=True)
    stiffness_length: float = _p(1.0, 0.0, 1.0, "length stiffness", lo_open=True)
    stiffness_bend: float = _p(0.5, 0.0, 1.0, "bending stiffness", lo_open=True)
    dt: float = _p(1.0, 0.0, 1e6, "time per step", lo_open=True)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            kind = f.metadata["kind"]
            if kind is bool:
                if isinstance(v, np.bool_):
                    v = bool(v)
                    object.__setattr__(self, f.name, v)
                if not isinstance(v, bool):
                    raise ParameterError(f"{f.name} must be true or false, got {v!r}")
                continue
            if kind is str:
                if v not in f.metadata["choices"]:
                    raise ParameterError(f"{f.name} must be one of "
                                         f"{', '.join(f.metadata['choices'])}, got {v!r}")
                continue
            if isinstance(v, (np.integer, np.floating)):  # NumPy scalars, of any width
                v = int(v) if isinstance(v, np.integer) else float(v)
                object.__setattr__(self, f.name, v)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParameterError(f"{f.name} must be a number, got {v!r}")
            if kind is int and int(v) != v:
                raise ParameterError(f"{f.name} must be a whole number, got {v!r}")
            if not math.isfinite(v):
                raise ParameterError(f"{f.name} must be finite, got {v!r}")
            lo, hi, lo_open, hi_open = f.metadata["range"]
            if v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
                lb, rb = "(" if lo_open else "[", ")" if hi_open else "]"
                raise ParameterError(
                    f"{f.name} = {v!r} is out of range {lb}{lo}, {hi}{rb}: {f.metadata['doc']}")

    @classmethod
    def paper_literal(cls, **changes) -> "Params":
        """The paper-literal (v1) model with its original defaults: the tearing law of the
        source paper, per-face flaking only (for comparison with the shear-lag default)."""
        return cls(tearing="paper", adhesion_decay=0.0025, tension=0.3, tension_growth=0.0011,
                   bond=1.0, bond_decay=0.0003, kappa=0.8, defect_bond=0.05,
                   region_flaking=False).replace(**changes)

    def replace(self, **changes) -> "Params":
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ParameterError(f"unknown parameters: {', '.join(sorted(unknown))}; known: "
                                 f"{', '.join(f.name for f in dataclasses.fields(self))}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> "Params":
        """Parameters from a TOML file, overriding the defaults, in one of two layouts: every
        parameter as a top-level key, or every parameter in a ``[params]`` table. A file with
        both (which one would win?), a ``params`` that is not a table, or a key that is not a
        parameter is refused with a :class:`ParameterError`."""
        try:
            with open(path, "rb") as fh:
                raw = fh.read()
        except FileNotFoundError:
            raise ParameterError(f"{path}: no such parameters file") from None
        except IsADirectoryError:
            raise ParameterError(f"{path}: is a directory, not a parameters file") from None
        except OSError as exc:
            raise ParameterError(f"{path}: cannot read it ({exc.strerror or exc})") from None
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise ParameterError(f"{path}: not a TOML file (not UTF-8 text)") from None
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"{path}: not valid TOML ({exc})") from None
        if "params" in data:
            table = data["params"]
            if not isinstance(table, dict):
                raise ParameterError(f"{path}: params must be a [params] table of parameters, "
                                     f"got params = {table!r}")
            rest = sorted(k for k in data if k != "params")
            if rest:
                raise ParameterError(f"{path}: has a [params] table and top-level keys "
                                     f"({', '.join(rest)}); put every parameter in one "
                                     "place: all in [params], or all at the top level")
            data = table
        nested = sorted(k for k, v in data.items() if isinstance(v, dict))
        if nested:
            raise ParameterError(f"{path}: tables are not parameters ({', '.join(nested)}); "
                                 "write parameters as top-level keys or in one [params] table")
        return cls().replace(**data)

    @classmethod
    def describe(cls) -> str:
        """A table of every parameter: default, range and meaning."""
        rows = []
        for f in dataclasses.fields(cls):
            rng = f.metadata.get("range")
            r = ("true/false" if f.metadata["kind"] is bool else
                 " | ".join(f.metadata["choices"]) if f.metadata["kind"] is str else
                 f"{rng[0]} .. {rng[1]}")
            rows.append(f"{f.name:20s} {str(f.default):>22s}  {r:>18s}  {f.metadata['doc']}")
        return "\n".join(rows)
