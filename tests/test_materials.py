"""Materials: the h_stop law, the velocity law and its inverse, the friction law, the validity domain."""

import math

import numpy as np
import pytest

from granchute.errors import PhysicsDomainError
from granchute.materials import (
    GLASS_BEADS,
    GRAVITY_M_S2,
    SAND,
    get_material,
    material_from_mapping,
    material_from_toml,
)


def test_hstop_matches_paper_caption_value_at_29_deg():
    # Forterre & Pouliquen (2003), figure 3: the caption's fit gives h_stop(29 deg) = 0.43 mm.
    assert GLASS_BEADS.hstop_m(29.0) * 1e3 == pytest.approx(0.43, abs=0.005)


def test_hstop_closed_form_and_derivative():
    th = np.linspace(21.5, 32.0, 30)
    t1, t2 = math.tan(math.radians(20.9)), math.tan(math.radians(32.76))
    expect = 1.65 * 0.5e-3 * ((t2 - t1) / (np.tan(np.radians(th)) - t1) - 1)
    np.testing.assert_allclose(GLASS_BEADS.hstop_m(th), expect, rtol=1e-14)
    eps = 1e-6
    num = (GLASS_BEADS.hstop_m(th + eps) - GLASS_BEADS.hstop_m(th - eps)) / math.radians(2 * eps)
    np.testing.assert_allclose(GLASS_BEADS.dhstop_dtheta_m(th), num, rtol=1e-6)


@pytest.mark.parametrize("mat,theta", [(GLASS_BEADS, 29.0), (GLASS_BEADS, 24.0), (SAND, 35.0), (SAND, 30.0)])
@pytest.mark.parametrize("convention", ["paper", "gray-edwards"])
def test_froude_and_thickness_are_inverse(mat, theta, convention):
    F = np.array([0.3, 0.6, 1.02, 2.0, 3.0])
    h = mat.thickness_from_froude_m(F, theta, convention=convention)
    np.testing.assert_allclose(mat.froude(h, theta, convention=convention), F, rtol=1e-12)


@pytest.mark.parametrize("mat,theta", [(GLASS_BEADS, 29.0), (SAND, 35.0)])
@pytest.mark.parametrize("convention", ["paper", "gray-edwards"])
def test_friction_law_balances_gravity_on_the_velocity_law(mat, theta, convention):
    h = mat.min_flowing_thickness_m(theta) * np.array([1.01, 1.5, 3.0, 10.0])
    u = mat.velocity_m_s(h, theta, convention=convention)
    np.testing.assert_allclose(mat.friction(h, u, theta, convention=convention),
                               math.tan(math.radians(theta)), rtol=1e-13)


def test_velocity_law_conventions_differ_by_sqrt_cos():
    h = 3e-3
    up = GLASS_BEADS.velocity_m_s(h, 29.0, convention="paper")
    ug = GLASS_BEADS.velocity_m_s(h, 29.0, convention="gray-edwards")
    assert ug / up == pytest.approx(math.sqrt(math.cos(math.radians(29.0))), rel=1e-14)
    assert up == pytest.approx(math.sqrt(GRAVITY_M_S2 * h) * 0.136 * h / GLASS_BEADS.hstop_m(29.0), rel=1e-14)


@pytest.mark.parametrize("theta", [20.9, 20.0, 32.76, 40.0])
def test_angles_outside_the_flowing_range_are_refused(theta):
    with pytest.raises(PhysicsDomainError, match=r"theta_deg=.*delta") as err:
        GLASS_BEADS.hstop_m(theta)
    assert "20.90" in str(err.value) and "32.76" in str(err.value)


def test_thickness_below_flowing_state_is_refused_for_beads_and_sand():
    with pytest.raises(PhysicsDomainError, match="h_m=0.0004"):
        GLASS_BEADS.velocity_m_s(0.4e-3, 29.0)
    # sand: u <= 0 below gamma h_stop / beta = 1.18 h_stop, although h > h_stop
    hs = float(SAND.hstop_m(35.0))
    assert SAND.min_flowing_thickness_m(35.0) == pytest.approx(hs * 0.77 / 0.65)
    with pytest.raises(PhysicsDomainError, match="thinnest flowing layer"):
        SAND.velocity_m_s(1.1 * hs, 35.0)
    assert SAND.velocity_m_s(1.19 * hs, 35.0) > 0


def test_non_positive_froude_is_refused():
    for F in (0.0, -1.0, math.nan):
        with pytest.raises(PhysicsDomainError, match="froude"):
            GLASS_BEADS.thickness_from_froude_m(F, 29.0)


def test_presets_carry_the_papers_values():
    assert (GLASS_BEADS.d_m, GLASS_BEADS.L_over_d, GLASS_BEADS.beta, GLASS_BEADS.gamma) == (0.5e-3, 1.65, 0.136, 0.0)
    assert GLASS_BEADS.la_m == pytest.approx(7.40 * 0.5e-3)
    assert (SAND.d_m, SAND.L_over_d, SAND.beta, SAND.gamma) == (0.8e-3, 2.03, 0.65, 0.77)
    assert SAND.la_m == pytest.approx(1.46e-3, abs=1e-5)  # figure 4: L_a = 1.82 d = 1.46 mm


def test_user_material_from_toml(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(
        "[flow.material]\nname = 'my-beads'\nd_m = 0.3e-3\nL_over_d = 1.4\ndelta1_deg = 21.0\n"
        "delta2_deg = 31.0\nbeta = 0.14\nla_over_d = 7.0\n"
    )
    mat = material_from_toml(path, "flow.material")
    assert mat.name == "my-beads" and mat.gamma == 0.0 and mat.L_m == pytest.approx(0.42e-3)
    derived = material_from_mapping({"base": "sand", "beta": 0.7})
    assert derived.beta == 0.7 and derived.gamma == SAND.gamma
    with pytest.raises(PhysicsDomainError, match="unknown keys"):
        material_from_mapping({"base": "sand", "bta": 0.7})
    with pytest.raises(PhysicsDomainError, match="delta1_deg < delta2_deg"):
        material_from_mapping({"base": "sand", "delta1_deg": 45.0})
    with pytest.raises(PhysicsDomainError, match="unknown"):
        get_material("gravel")
