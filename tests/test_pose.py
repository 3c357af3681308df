"""Property tests of the SPEC §1 pose algebra."""
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.pose import ominus, oplus, to_mm_deg, wrap_angle

coord = st.floats(-2.0, 2.0, allow_nan=False)
ang = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coord, coord, coord, ang).map(np.array)
sym = st.sampled_from([1, 2, 3, 4, 6, 8])


@given(pose, pose)
def test_oplus_inverts_ominus(p, g):
    """p ⊕ (g ⊖ p) = g (position exactly, yaw modulo 2π)."""
    r = oplus(p, ominus(g, p))
    assert np.allclose(r[:3], g[:3], atol=1e-9)
    assert abs(wrap_angle(r[3] - g[3])) < 1e-9


@given(pose, pose, sym)
def test_ominus_symmetric_yaw_is_equivalent(p, g, n):
    """With symmetry n, p ⊕ (g ⊖ p) reaches a yaw equivalent to g's under 2π/n."""
    r = oplus(p, ominus(g, p, n))
    k = (r[3] - g[3]) / (2 * math.pi / n)
    assert abs(k - round(k)) < 1e-7


@given(ang, sym)
def test_wrap_range(a, n):
    w = float(wrap_angle(a, n))
    half = math.pi / n
    assert -half < w <= half + 1e-12
    k = (a - w) / (2 * half)
    assert abs(k - round(k)) < 1e-7


@given(ang)
def test_round_symmetry_has_no_yaw(a):
    assert wrap_angle(a, 0) == 0.0


def test_wrap_boundary_is_half_open():
    assert wrap_angle(math.pi, 1) == math.pi
    assert wrap_angle(-math.pi, 1) == math.pi
    assert math.isclose(wrap_angle(math.pi / 2, 2), math.pi / 2)
    assert math.isclose(wrap_angle(-math.pi / 2, 2), math.pi / 2)


@given(pose, pose)
def test_delta_is_in_current_yaw_frame(p, g):
    """Rotating the world about z changes nothing relative: Δp is invariant."""
    d = ominus(g, p)
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    p2, g2 = p.copy(), g.copy()
    p2[:2], g2[:2] = R @ p[:2], R @ g[:2]
    p2[3] += th
    g2[3] += th
    assert np.allclose(ominus(g2, p2), d, atol=1e-9)


def test_known_values():
    # Goal 1 cm ahead along world x, TCP yawed +90°: the goal is at -y in the TCP frame.
    d = ominus([0.01, 0, 0.1, 0.0], [0, 0, 0.2, math.pi / 2])
    assert np.allclose(d, [0.0, -0.01, -0.1, -math.pi / 2])
    assert np.allclose(to_mm_deg(d), [0.0, -10.0, -100.0, -90.0])


@settings(max_examples=50)
@given(st.lists(pose, min_size=2, max_size=6))
def test_batched_matches_scalar(ps):
    P = np.stack(ps)
    G = P[::-1].copy()
    D = ominus(G, P, 2)
    for i in range(len(P)):
        assert np.allclose(D[i], ominus(G[i], P[i], 2))
