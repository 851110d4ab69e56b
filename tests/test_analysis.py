"""Analysis metrics against values worked out by hand on small constructed meshes: crack
length and density, fragments and their sizes, T/Y/X junctions, area fractions, peel height and
the ISO 4628-5 flaking grade."""

import numpy as np
import pytest

from jaxfilm import analysis


def fan(n=12, r=2.0, rotate=None):
    """A disc of n triangles around vertex 0, rim vertex i at angle 360 i / n degrees (CCW,
    normal +z; ``rotate`` maps the whole fan by a 3x3 rotation)."""
    a = 2 * np.pi * np.arange(n) / n
    v = np.r_[[[0.0, 0.0, 0.0]], np.c_[r * np.cos(a), r * np.sin(a), np.zeros(n)]]
    f = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)])
    return (v if rotate is None else v @ rotate.T), f


def spokes(*degrees, n=12):
    return [(0, 1 + int(round(d / (360 / n)))) for d in degrees]


def strip(n=6):
    """n unit quads along x, each split on its diagonal: faces 2i = [a, b, c], 2i + 1 =
    [a, c, d]. Rung x = i (interior for 0 < i < n) joins faces 2i - 2 and 2i + 1, so the faces
    form the chain 1 - 0 - 3 - 2 - 5 - 4 - ... - 2n - 1 - 2n - 2."""
    v = np.r_[np.c_[np.arange(n + 1), np.zeros(n + 1), np.zeros(n + 1)],
              np.c_[np.arange(n + 1), np.ones(n + 1), np.zeros(n + 1)]].astype(float)
    f = []
    for i in range(n):
        a, b, c, d = i, i + 1, n + 2 + i, n + 1 + i
        f += [[a, b, c], [a, c, d]]
    return v, np.array(f)


def rung(i, n=6):
    return (i, n + 1 + i)


def test_crack_length_and_density_of_three_spokes():
    r = 2.0
    v, f = fan(r=r)
    fr = analysis.build_frame(v, f, torn=spokes(0, 90, 180))
    assert analysis.crack_length(fr) == pytest.approx(3 * r)
    area = 12 * 0.5 * r * r * np.sin(np.radians(30))                  # = 3 r^2
    mean_edge = (12 * r + 12 * 2 * r * np.sin(np.radians(15))) / 24   # spokes and rim
    d, d_edge = analysis.crack_density(fr)
    assert d == pytest.approx(3 * r / area)
    assert d_edge == pytest.approx(3 * r / area * mean_edge)
    # a "torn" boundary (rim) edge is no crack
    rim = analysis.build_frame(v, f, torn=spokes(0, 90, 180) + [(1, 2)])
    assert analysis.crack_length(rim) == pytest.approx(3 * r)


def test_junction_types_by_angle():
    v, f = fan()
    t = analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 90, 180)))
    assert (t.T, t.Y, t.X, t.ends) == (1, 0, 0, 3)
    np.testing.assert_allclose(t.gaps[0], [180, 90, 90], atol=1e-9)
    assert t.vertices["T"].tolist() == [0]
    y = analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 120, 240)))
    assert (y.T, y.Y, y.X) == (0, 1, 0)
    np.testing.assert_allclose(y.gaps[0], [120, 120, 120], atol=1e-9)
    x = analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 90, 180, 270)))
    assert (x.T, x.Y, x.X, x.ends) == (0, 0, 1, 4)
    line = analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 180)))
    assert (line.T, line.Y, line.X, line.ends) == (0, 0, 0, 2)
    # a spoke between two flaked-off faces is no crack: the X is a T again
    gone = [i for i, face in enumerate(f) if 0 in face and 10 in face]  # beside the 270 spoke
    flaked = analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 90, 180, 270),
                                                     removed=gone))
    assert len(gone) == 2 and (flaked.T, flaked.X) == (1, 0)
    # the threshold: largest angle 150 degrees is a T at t_angle 150, a Y at 160
    fr = analysis.build_frame(v, f, torn=spokes(0, 150, 210))
    assert analysis.junctions(fr, t_angle=150).T == 1
    assert analysis.junctions(fr, t_angle=160).Y == 1


def test_junction_angles_are_measured_in_the_tangent_plane():
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, 0, s], [0, 1, 0],
                                                                  [-s, 0, c]])
    v, f = fan(rotate=rot)
    assert analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 90, 180))).T == 1
    assert analysis.junctions(analysis.build_frame(v, f, torn=spokes(0, 120, 240))).Y == 1


def test_junction_branches_followed_for_reach_edges():
    # a crack 0-1-2 bending at vertex 1 (a degree-2 vertex) meets at 0 two straight
    # branches: seen from 0 one edge away the branch to 1 points at 90 degrees, two edges
    # away it points at 2 (at 135 degrees)
    v = np.array([[0, 0, 0], [0, 1, 0], [-1, 1.2, 0], [1, 0, 0], [-1, 0, 0], [1, 1, 0],
                  [-1, -1, 0], [1, -1, 0], [0, -1, 0], [-2, 2.4, 0]], float)
    from scipy.spatial import Delaunay

    f = Delaunay(v[:, :2]).simplices
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    flip = np.cross(e1, e2)[:, 2] < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    edges = {tuple(sorted(e)) for t in f for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))}
    torn = [(0, 1), (1, 2), (0, 3), (0, 4)]
    assert all(tuple(sorted(e)) in edges for e in torn), "construction lost an edge"
    fr = analysis.build_frame(v, f, torn=torn)
    near = analysis.junctions(fr, reach=1)
    far = analysis.junctions(fr, reach=2)
    np.testing.assert_allclose(near.gaps[0], [90, 90, 180][::-1], atol=1e-9)
    far_angle = np.degrees(np.arctan2(1.2, -1.0))            # direction 0 -> 2
    np.testing.assert_allclose(sorted(far.gaps[0]), sorted([far_angle, 180 - far_angle, 180]),
                               atol=1e-9)
    assert near.T == 1 and far.T == 1


def test_fragments_and_sizes_on_a_strip():
    v, f = strip()
    # rungs at x = 1 and x = 4 cut the strip into 2, 6 and 4 faces; removing face 4 (the
    # chain's middle) splits the six into 3 + 2
    fr = analysis.build_frame(v, f, torn=[rung(1), rung(4)], removed=[4])
    frags = analysis.fragments(fr)
    assert frags.count == 4
    np.testing.assert_allclose(frags.area, [2.0, 1.5, 1.0, 1.0])
    assert frags.faces.tolist()[:2] == [4, 3] and sorted(frags.faces[2:]) == [2, 2]
    assert frags.labels[4] == -1
    assert len({frags.labels[i] for i in (0, 1)}) == 1 and frags.labels[0] != frags.labels[2]
    edges, counts = analysis.size_distribution(frags)
    assert edges.tolist() == [1, 2, 4, 8] and counts.tolist() == [0, 3, 1]
    whole = analysis.fragments(analysis.build_frame(v, f))
    assert whole.count == 1 and whole.faces.tolist() == [12]


def test_area_fractions_and_peel_height():
    v, f = strip()
    sep = np.zeros(len(v), bool)
    sep[[0, 1, 7, 8]] = True               # the corners of quad 0
    pos = v.copy()
    pos[8, 2] = 0.25                       # lifted 0.25 off the plate (normal +z)
    fr = analysis.build_frame(v, f, removed=[10], separated=sep, positions=pos)  # chain end
    s, fl = analysis.area_fractions(fr)
    assert s == pytest.approx((1.0 + 0.5) / 6.0)
    assert fl == pytest.approx(0.5 / 6.0)
    h = analysis.peel_height(fr)
    assert h[8] == pytest.approx(0.25) and np.abs(np.delete(h, 8)).max() == 0
    m = analysis.metrics(fr)
    assert m["peel_max"] == pytest.approx(0.25) and m["peel_mean"] == pytest.approx(0.0625)
    assert m["iso_grade"] == 4 and m["fragments"] == 1
    for k in ("median_piece", "dangling_ends", "torn_beside_flakes"):    # the rows carry them
        assert m[k] == getattr(analysis, k)(fr), k


@pytest.mark.parametrize("fraction, grade", [
    (0.0, 0), (0.0009, 0), (0.001, 1), (0.0029, 1), (0.003, 2), (0.0099, 2), (0.01, 3),
    (0.029, 3), (0.03, 4), (0.149, 4), (0.15, 5), (1.0, 5)])
def test_iso_4628_5_grades(fraction, grade):
    assert analysis.flaking_grade(fraction) == grade


def test_iso_grade_rejects_nonsense():
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="flaked fraction"):
            analysis.flaking_grade(bad)


def test_build_frame_rejects_a_non_edge():
    v, f = strip()
    with pytest.raises(ValueError, match="not an edge"):
        analysis.build_frame(v, f, torn=[(0, 13)])


def test_junction_on_a_closed_crack_loop_stays_finite():
    from scipy.spatial import Delaunay

    a1 = np.radians(np.arange(6) * 60.0)
    a2 = np.radians(np.arange(12) * 30.0 + 15.0)
    v = np.r_[[[0.0, 0.0, 0.0]], np.c_[np.cos(a1), np.sin(a1), np.zeros(6)],
              np.c_[2 * np.cos(a2), 2 * np.sin(a2), np.zeros(12)]]
    f = Delaunay(v[:, :2]).simplices
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    flip = np.cross(e1, e2)[:, 2] < 0
    f[flip] = f[flip][:, [0, 2, 1]]
    # spokes to ring vertices 1 and 2 and the ring edge 1-2 close a loop; spoke 4 makes 0 a
    # three-way junction
    fr = analysis.build_frame(v, f, torn=[(0, 1), (0, 2), (1, 2), (0, 4)])
    for reach in (1, 3, 6):
        j = analysis.junctions(fr, reach=reach)
        assert j.T + j.Y == 1 and np.isfinite(j.gaps).all()
        assert j.gaps.sum() == pytest.approx(360.0)


def test_median_piece_is_area_weighted():
    v, f = strip()
    # pieces of 2, 6 and 4 faces (areas 1, 3, 2): half the film lies in pieces of >= 6 faces
    fr = analysis.build_frame(v, f, torn=[rung(1), rung(4)])
    assert analysis.median_piece(fr) == 6
    assert analysis.median_piece(analysis.build_frame(v, f)) == 12
    everything = analysis.build_frame(v, f, removed=list(range(12)))
    assert analysis.median_piece(everything) == 0.0


def test_dangling_ends_skip_cracks_that_reach_a_boundary_or_a_hole():
    v, f = fan()
    # a spoke from the centre to the rim: its rim end is on the boundary, the centre dangles
    one = analysis.build_frame(v, f, torn=spokes(0))
    assert analysis.dangling_ends(one) == 1
    # two spokes in line through the centre: a crack from rim to rim, no dangling end
    assert analysis.dangling_ends(analysis.build_frame(v, f, torn=spokes(0, 180))) == 0
    # one spoke beside a flaked face: its centre end touches the hole
    holed = analysis.build_frame(v, f, torn=spokes(0), removed=[6])
    assert analysis.dangling_ends(holed) == 0


def test_torn_beside_flakes_counts_edges_of_flaked_faces():
    v, f = fan()
    # spokes at 0 and 30 degrees bound face 0; with it flaked both border a flake, the spoke
    # at 180 does not
    fr = analysis.build_frame(v, f, torn=spokes(0, 30, 180), removed=[0])
    assert analysis.torn_beside_flakes(fr) == pytest.approx(2 / 3)
    assert analysis.torn_beside_flakes(analysis.build_frame(v, f)) == 0.0
