import numpy as np
import pytest

from aec_events import geometry as g


@pytest.mark.parametrize("point", [(0.1, -0.2, 0.6), (-0.3, 0.25, 1.2), (0.0, 0.0, 0.3)])
def test_optical_axes_meet_at_fixation_point(point):
    P, T, V = (float(a) for a in g.fixation_angles(point))
    c_l, c_r = g.eye_centres()
    th_l, th_r = g.eye_pans(P, V)
    for centre, pan in ((c_l, th_l), (c_r, th_r)):
        axis = g.eye_rotation(T, pan)[:, 2]
        to_point = np.asarray(point) - centre
        # the point lies on the axis: no component perpendicular to it
        assert np.linalg.norm(np.cross(axis, to_point)) < 1e-12
        assert axis @ to_point > 0


def test_helmholtz_round_trip(rng):
    for _ in range(200):
        tilt, pan, torsion = rng.uniform(-60, 60, 3)
        back = g.helmholtz_from_rotation(g.eye_rotation(tilt, pan, torsion))
        assert np.allclose(back, (tilt, pan, torsion), atol=1e-9)


def test_positive_angles_follow_the_conventions():
    assert g.eye_rotation(10, 0)[1, 2] < 0      # tilt > 0 looks up (y is down)
    assert g.eye_rotation(0, 10)[0, 2] > 0      # pan > 0 looks right
    th_l, th_r = g.eye_pans(0.0, 4.0)
    assert th_l > 0 > th_r                       # vergence > 0 converges


def test_eq1_agrees_with_exact_listing_to_second_order():
    def err(a):
        P = T = a
        exact = g.listing_torsion_exact(P, T)
        eq1, _ = g.listing_l2(P, T, 0.0)
        return abs(exact - eq1), abs(float(eq1))
    e20, m20 = err(20.0)
    assert abs(e20) < 0.1 and m20 > 3.4          # exact -3.56 against Eq. 1's -3.49
    # the residual is of higher than second order: halving the angles shrinks it > 4x
    for a in (20.0, 10.0, 5.0):
        assert err(a / 2)[0] < err(a)[0] / 6


def test_l2_is_exact_listing_per_eye_to_second_order():
    P, T, V = 6.0, 8.0, 10.0
    th_l, th_r = g.eye_pans(P, V)
    psi_l, psi_r = g.listing_torsion_exact(th_l, T), g.listing_torsion_exact(th_r, T)
    cs, cg = g.listing_l2(P, T, V)
    assert abs((psi_l + psi_r) / 2 - cs) < 0.01
    assert abs((psi_r - psi_l) - cg) < 0.01


def test_offset_moves_the_cyclovergence_target():
    _, cg0 = g.listing_l2(5, 10, 8, 0.0)
    _, cg15 = g.listing_l2(5, 10, 8, 15.0)
    assert np.isclose(cg0 - cg15, 15.0)
