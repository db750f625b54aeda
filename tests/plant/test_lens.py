"""The lens curve: continuity, calibration points, inverse, magnification, projection."""

import math

import numpy as np
import pytest

from escher.services.optics.lens import LensModel

LENS = LensModel()
EPS = 1e-12


def test_calibration_points():
    assert LENS.radius(math.radians(20.0)) == pytest.approx(140.0, abs=1e-9)
    assert LENS.f0 / LENS.k == pytest.approx(7.7)
    assert LENS.k == pytest.approx(131.8, abs=0.05)
    assert LENS.radius(math.radians(60.0)) == pytest.approx(232.0, abs=0.1)
    assert LENS.r_max < LENS.width / 2


@pytest.mark.parametrize("edge_deg", [2.5, 20.0])
def test_continuity(edge_deg):
    t = math.radians(edge_deg)
    assert LENS.radius(t - EPS) == pytest.approx(LENS.radius(t + EPS), abs=1e-8)
    assert LENS.radius(t) == pytest.approx(LENS.radius(t + EPS), abs=1e-8)


def test_slope_continuous_at_theta1():
    t, h = math.radians(20.0), 1e-6
    left = (LENS.radius(t) - LENS.radius(t - h)) / h
    right = (LENS.radius(t + h) - LENS.radius(t)) / h
    assert left == pytest.approx(right, rel=1e-4)
    assert right == pytest.approx(LENS.k, rel=1e-4)


def test_inverse_round_trip():
    theta = np.linspace(0.0, math.radians(60.0), 2001)
    assert np.abs(LENS.angle(LENS.radius(theta)) - theta).max() < 1e-12
    r = np.linspace(0.0, LENS.r_max, 2001)
    assert np.abs(LENS.radius(LENS.angle(r)) - r).max() < 1e-9


def test_resolution_matches_derivative_and_magnification():
    theta = np.radians(np.array([1.0, 5.0, 12.0, 30.0, 50.0]))
    h = 1e-7
    numeric = (LENS.radius(theta + h) - LENS.radius(theta - h)) / (2 * h)
    assert np.allclose(LENS.resolution(theta), numeric, rtol=1e-5)
    assert LENS.resolution(0.0) / LENS.resolution(math.radians(40.0)) == pytest.approx(7.7)
    assert LENS.resolution_deg(0.0) == pytest.approx(17.7, abs=0.05)
    assert LENS.resolution_deg(40.0) == pytest.approx(2.30, abs=0.01)


def test_project_unproject_round_trip():
    rng = np.random.default_rng(0)
    u = rng.uniform(0, 479, 5000)
    v = rng.uniform(0, 479, 5000)
    keep = LENS.in_field(u, v)
    rays = LENS.unproject(u[keep], v[keep])
    assert np.allclose(np.linalg.norm(rays, axis=-1), 1.0)
    pu, pv, vis = LENS.project(rays * 3.0)
    assert vis.all()
    assert np.abs(pu - u[keep]).max() < 1e-9 and np.abs(pv - v[keep]).max() < 1e-9


def test_axis_lands_at_centre_and_axes_convention():
    u, v, vis = LENS.project(np.array([0.0, 0.0, 2.0]))
    assert vis and (float(u), float(v)) == ((LENS.width - 1) / 2, (LENS.height - 1) / 2)
    u, _, _ = LENS.project(np.array([0.1, 0.0, 1.0]))  # +x is image right
    v2 = LENS.project(np.array([0.0, 0.1, 1.0]))[1]  # +y is image down
    assert u > 239.5 and v2 > 239.5


def test_outside_field_is_invisible_not_wrapped():
    dirs = np.array([[math.sin(math.radians(a)), 0.0, math.cos(math.radians(a))] for a in (59.9, 60.1, 90, 135, 180)])
    u, v, vis = LENS.project(dirs)
    assert vis.tolist() == [True, False, False, False, False]
    assert np.isnan(u[1:]).all() and np.isnan(v[1:]).all()


def test_constants_are_configuration():
    other = LensModel(r_theta1_px=100.0, width=320, height=320)
    assert other.radius(math.radians(20.0)) == pytest.approx(100.0)
    with pytest.raises(ValueError):
        LensModel(theta0_deg=30.0)
