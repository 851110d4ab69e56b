"""The XDMF 3 sidecar of a trajectory, so that ParaView opens it as a time series of triangle
meshes (the HDF5 file holds the data; the sidecar only points into it)."""

from __future__ import annotations

import os
import pathlib

import numpy as np

from .layout import STAINS, TrajectoryError
from .reader import open_trajectory

__all__ = ["write_xdmf"]


def write_xdmf(h5path, out=None) -> pathlib.Path:
    """Write an XDMF 3 sidecar so ParaView opens the trajectory as a time series of triangle
    meshes, with ``separated`` (per point), ``removed`` (per cell) and any stains as attributes.
    It points into the HDF5 file (hyperslabs of ``position``, ``xdmf_faces``, ...; by a path
    relative to ``out``), holding no data itself. Default ``out``: the trajectory path with
    suffix ``.xdmf``."""
    h5path = pathlib.Path(h5path)
    out = pathlib.Path(out) if out is not None else h5path.with_suffix(".xdmf")
    with open_trajectory(h5path) as t:
        n = t.n_frames
        live = t.read("particles/film/n_live/value", slice(0, n))
        pos = t.f["particles/film/position/value"]
        S, pdt = pos.shape[1], pos.dtype.itemsize
        F = t.geometry.faces.shape[0]
        stains = [(k, t.f[f"particles/film/{k}/value"].dtype.itemsize) for k in STAINS
                  if k in t.f["particles/film"]]
        times = t.times
        rows = t.commit.xdmf_rows
        row_of = np.searchsorted(t.read("jaxfilm/xdmf_faces/step", slice(0, rows)), t.steps,
                                 side="right") - 1
    src = pathlib.Path(os.path.relpath(h5path.resolve(), out.resolve().parent)).as_posix()

    def slab(key, i, count, full, ntype, prec):
        k = len(full)
        sel = [i] + [0] * (k - 1) + [1] * k + [1] + list(count)
        return (f'<DataItem ItemType="HyperSlab" Dimensions="{" ".join(map(str, count))}" '
                f'Type="HyperSlab"><DataItem Dimensions="3 {k}" Format="XML">'
                f'{" ".join(map(str, sel))}</DataItem>'
                f'<DataItem Dimensions="{" ".join(map(str, full))}" NumberType="{ntype}" '
                f'Precision="{prec}" Format="HDF">{src}:/{key}</DataItem></DataItem>')

    grids = []
    for i in range(n):
        L = int(live[i])
        attrs = [("separated", "Node", "particles/film/separated/value", (L,), (n, S), "UChar",
                  1), ("removed", "Cell", "connectivity/film/removed/value", (F,), (n, F),
                       "UChar", 1)]
        attrs += [(k, "Node", f"particles/film/{k}/value", (L,), (n, S), "Float", p)
                  for k, p in stains]
        a = "".join(f'<Attribute Name="{name}" AttributeType="Scalar" Center="{c}">'
                    f'{slab(key, i, cnt, full, nt, pr)}</Attribute>'
                    for name, c, key, cnt, full, nt, pr in attrs)
        grids.append(
            f'<Grid Name="frame {i}" GridType="Uniform"><Time Value="{float(times[i])!r}"/>'
            f'<Topology TopologyType="Triangle" NumberOfElements="{F}">'
            f'{slab("jaxfilm/xdmf_faces/value", row_of[i], (F, 3), (rows, F, 3), "Int", 4)}'
            f'</Topology>'
            f'<Geometry GeometryType="XYZ">'
            f'{slab("particles/film/position/value", i, (L, 3), (n, S, 3), "Float", pdt)}'
            f'</Geometry>{a}</Grid>')
    text = ('<?xml version="1.0" ?>\n<Xdmf Version="3.0"><Domain>'
            '<Grid Name="film" GridType="Collection" CollectionType="Temporal">\n'
            + "\n".join(grids) + "\n</Grid></Domain></Xdmf>\n")
    tmp = out.with_name(out.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, out)
    except OSError as exc:
        raise TrajectoryError(f"{out}: cannot write the XDMF sidecar ({exc})") from None
    return out
