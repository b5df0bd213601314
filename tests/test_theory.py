"""Linear stability theory against the paper's numbers, closed forms, classical thresholds and stiff limits."""

import math

import numpy as np
import pytest

from granchute import theory as T
from granchute.errors import PhysicsDomainError
from granchute.materials import GLASS_BEADS, GRAVITY_M_S2, SAND

BEADS_29 = T.flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")


# ----------------------------------------------------------------------------- paper's numbers
def test_critical_froude_alpha_1_is_two_thirds():
    # Forterre & Pouliquen (2003) eq. 4.21 with gamma = 0: F_c = 2/3 exactly.
    assert T.critical_froude(alpha=1.0) == pytest.approx(2.0 / 3.0, rel=1e-14)


def test_critical_froude_bagnold_profile():
    # §5.4: alpha = 5/4 gives 0.89 in the paper; solving c0 = c+ gives 2/sqrt(5) = 0.8944.
    assert T.critical_froude(alpha=1.25) == pytest.approx(2 / math.sqrt(5), rel=1e-12)
    assert round(T.critical_froude(alpha=1.25), 2) == 0.89


def test_critical_froude_linear_profile():
    # §5.4 prints 1.03 for alpha = 4/3, but the criterion (5/2 - alpha)^2 - alpha(alpha - 1) = 1/F^2
    # gives F_c = 1/sqrt(49/36 - 4/9) = 6/sqrt(33) = 1.0445: the paper's 1.03 is a rounding/typo, and
    # granchute reports the solved value.
    assert T.critical_froude(alpha=4.0 / 3.0) == pytest.approx(6 / math.sqrt(33), rel=1e-12)
    assert T.critical_froude(alpha=4.0 / 3.0) == pytest.approx(1.044, abs=5e-4)


@pytest.mark.parametrize("theta", [32.0, 33.0, 34.0, 35.0, 36.0])
def test_sand_critical_froude_is_about_0_10(theta):
    # eq. 6.2: F_c = (2/3)(1 - 0.77/sqrt(cos theta)) "of the order of 0.1" over 32-36 deg.
    Fc = T.critical_froude(alpha=1.0, gamma=SAND.gamma, theta_deg=theta)
    assert Fc == pytest.approx((2 / 3) * (1 - 0.77 / math.sqrt(math.cos(math.radians(theta)))), rel=1e-12)
    assert abs(Fc - 0.10) < 0.012


@pytest.mark.parametrize("alpha", [1.0, 1.1, 1.25, 4 / 3])
@pytest.mark.parametrize("theta", [30.0, 35.0, 40.0])
def test_critical_froude_closed_form_equals_root_of_criterion_for_sand(alpha, theta):
    Fc = T.critical_froude(alpha=alpha, gamma=SAND.gamma, theta_deg=theta)
    st = T.flow_state(SAND, theta, froude=Fc, alpha=alpha, model="inviscid")
    cplus = T.gravity_wave_speeds(Fc, alpha)[0]
    assert st.coeffs.c0 == pytest.approx(float(cplus), rel=1e-10)


def test_critical_thickness_glass_beads():
    # docs/physics.md: h_c = (2/3)(sqrt(cos theta)/beta) h_stop: 1.955 mm at 29 deg, 5.64 mm at 26 deg.
    assert T.critical_thickness_m(GLASS_BEADS, 29.0) * 1e3 == pytest.approx(1.955, abs=5e-4)
    assert T.critical_thickness_m(GLASS_BEADS, 26.0) * 1e3 == pytest.approx(5.64, abs=5e-3)


@pytest.mark.parametrize("convention", ["paper", "gray-edwards"])
@pytest.mark.parametrize("mat,theta,F", [(GLASS_BEADS, 29.0, 1.02), (GLASS_BEADS, 23.0, 0.5), (SAND, 35.0, 0.4)])
def test_closed_form_coefficients_equal_complex_step_of_friction_law(mat, theta, F, convention):
    st = T.flow_state(mat, theta, froude=F, convention=convention)
    c = T.friction_coefficients(lambda u, h: mat.friction(h, u, theta, convention=convention), st.h_m, st.u_m_s)
    assert c.a == pytest.approx(st.coeffs.a, rel=1e-10)
    assert c.b == pytest.approx(st.coeffs.b, rel=1e-10)


def test_beads_coefficient_a_has_the_simple_form():
    t, t1, t2 = (math.tan(math.radians(x)) for x in (29.0, 20.9, 32.76))
    assert BEADS_29.coeffs.a == pytest.approx((t - t1) * (t2 - t) / (t2 - t1), rel=1e-12)
    assert BEADS_29.coeffs.c0 == pytest.approx(2.5, rel=1e-14)


def test_generic_root_finding_matches_closed_form_for_pouliquen_law():
    Fc = T.critical_froude_root(lambda u, h: SAND.friction(h, u, 34.0), 34.0)
    assert Fc == pytest.approx(T.critical_froude(gamma=SAND.gamma, theta_deg=34.0), rel=1e-8)


# ----------------------------------------------------------------------------- classical laws
def test_chezy_friction_gives_froude_two():
    theta = 3.0
    cos_t = math.cos(math.radians(theta))

    def mu(u, h):  # wall stress Cf u^2 over rho g h cos theta
        return 0.01 * u**2 / (GRAVITY_M_S2 * h * cos_t)

    Fc = T.critical_froude_root(mu, theta, base_state=lambda F: (1e-2, F * math.sqrt(GRAVITY_M_S2 * 1e-2 * cos_t)))
    assert Fc == pytest.approx(2.0, rel=1e-9)


def test_manning_friction_gives_three_halves():
    theta = 3.0

    def mu(u, h):
        return 0.002 * u**2 / h ** (4.0 / 3.0)

    assert T.critical_froude_root(mu, theta) == pytest.approx(1.5, rel=1e-9)


@pytest.mark.parametrize("theta", [2.0, 10.0, 30.0])
def test_laminar_film_gives_reynolds_cot_theta(theta):
    nu = 1e-6
    cos_t = math.cos(math.radians(theta))

    def mu(u, h):  # wall stress 3 rho nu u / h over rho g h cos theta
        return 3 * nu * u / (GRAVITY_M_S2 * h**2 * cos_t)

    Fc = T.critical_froude_root(mu, theta, alpha=6.0 / 5.0)
    h0, u0 = T._base_state_from_friction(mu, theta, Fc)
    assert u0 * h0 / nu == pytest.approx(1.0 / math.tan(math.radians(theta)), rel=1e-8)


# ----------------------------------------------------------------------------- limits of the branch
@pytest.mark.parametrize("alpha", [1.0, 1.25])
@pytest.mark.parametrize("F", [0.8, 1.0, 1.02, 2.0])
def test_sigma_max_closed_form_is_inviscid_high_frequency_limit(alpha, F):
    st = T.flow_state(GLASS_BEADS, 29.0, froude=F, alpha=alpha, model="inviscid")
    k = T.spatial_branch(np.array([1e6, 1e8]), froude=F, a=st.coeffs.a, b=st.coeffs.b, alpha=alpha)
    smax = T.sigma_max_dimless(st.coeffs, F, alpha)
    assert -k.imag[-1] == pytest.approx(smax, rel=1e-7, abs=1e-12)
    if alpha == 1.0:  # eq. 6.3
        assert smax == pytest.approx(st.coeffs.a * (st.coeffs.c0 - 1 - 1 / F) / (2 * (F + 1)), rel=1e-12)


@pytest.mark.parametrize("model", ["inviscid", "viscous"])
@pytest.mark.parametrize("F", [0.5, 1.02, 2.5])
def test_phase_velocity_tends_to_kinematic_speed_at_low_frequency(model, F):
    st = T.flow_state(GLASS_BEADS, 29.0, froude=F, model=model)
    v = T.dispersion(st, [1e-7]).phase_velocity_m_s[0]
    assert v == pytest.approx(st.kinematic_wave_speed_m_s, rel=1e-6)


@pytest.mark.parametrize("F", [0.5, 1.02, 2.5])
def test_phase_velocity_tends_to_gravity_speed_at_high_frequency_inviscid(F):
    st = T.flow_state(GLASS_BEADS, 29.0, froude=F, model="inviscid")
    v = T.dispersion(st, [1e7]).phase_velocity_m_s[0]
    assert v == pytest.approx(st.gravity_wave_speed_m_s, rel=1e-8)


def test_viscous_branch_joins_the_diffusive_root_at_high_frequency():
    # docs/physics.md: at realistic Re the growing branch becomes k ~ sqrt(i Re w): v_phi grows without bound.
    w = np.array([1e4, 1e6])
    k = T.spatial_branch(w, froude=1.02, a=BEADS_29.coeffs.a, b=BEADS_29.coeffs.b, inv_re=BEADS_29.inv_reynolds)
    diffusive = np.sqrt(1j * w / BEADS_29.inv_reynolds)
    np.testing.assert_allclose(k, diffusive, rtol=0.05)


# ----------------------------------------------------------------------------- viscous cutoff
def test_cutoff_matches_design_value_for_beads_at_29_deg():
    # docs/cli.md: f_c = 8.37 Hz for glass beads at 29 deg, F = 1.02 (granchute's nu convention).
    assert T.cutoff_frequency_hz(BEADS_29) == pytest.approx(8.37, abs=0.005)


def test_cutoff_matches_reference_closed_form_for_beads():
    # docs/physics.md: w_c^2 = (9/2)(beta g cos^2 / (h_stop sin)) a F (1 + 1/F)^2 (3F/2 - 1).
    th = math.radians(29.0)
    F, a = 1.02, BEADS_29.coeffs.a
    wc2 = 4.5 * 0.136 * GRAVITY_M_S2 * math.cos(th) ** 2 / (GLASS_BEADS.hstop_m(29.0) * math.sin(th))
    wc2 *= a * F * (1 + 1 / F) ** 2 * (1.5 * F - 1)
    assert T.cutoff_frequency_hz(BEADS_29) == pytest.approx(math.sqrt(wc2) / (2 * math.pi), rel=1e-12)


@pytest.mark.parametrize("mat,theta,F,alpha", [
    (GLASS_BEADS, 29.0, 1.02, 1.0), (GLASS_BEADS, 26.0, 0.8, 1.0), (GLASS_BEADS, 29.0, 1.3, 1.25),
    (SAND, 35.0, 0.5, 1.0), (GLASS_BEADS, 31.5, 3.0, 1.0),
])
def test_cutoff_closed_form_equals_root_of_sigma(mat, theta, F, alpha):
    st = T.flow_state(mat, theta, froude=F, alpha=alpha)
    fc = T.cutoff_frequency_hz(st)
    assert fc is not None
    assert T.cutoff_frequency_root_hz(st) == pytest.approx(fc, rel=1e-6)
    s = T.dispersion(st, [0.5 * fc, 2 * fc]).sigma_per_m
    assert s[0] > 0 > s[1]


def test_cutoff_vanishes_as_froude_tends_to_threshold():
    fcs = [T.cutoff_frequency_hz(T.flow_state(GLASS_BEADS, 29.0, froude=2 / 3 + d)) for d in (1e-2, 1e-4, 1e-6)]
    assert all(f is not None for f in fcs)
    assert fcs[0] > fcs[1] > fcs[2] > 0
    assert fcs[2] < 0.02 * fcs[0]  # f_c ~ sqrt(F - F_c)


def test_no_cutoff_for_inviscid_or_stable_flow():
    assert T.cutoff_frequency_hz(T.flow_state(GLASS_BEADS, 29.0, froude=1.02, model="inviscid")) is None
    assert T.cutoff_frequency_root_hz(T.flow_state(GLASS_BEADS, 29.0, froude=1.02, model="inviscid")) is None
    stable = T.flow_state(GLASS_BEADS, 29.0, froude=0.5)
    assert not stable.unstable and T.cutoff_frequency_hz(stable) is None
    assert np.all(T.dispersion(stable, np.linspace(0.1, 30, 50)).sigma_per_m < 0)


def test_neutral_curve_has_cutoff_only_above_critical_thickness():
    hc = T.critical_thickness_m(GLASS_BEADS, 29.0)
    nc = T.neutral_curve(GLASS_BEADS, 29.0, np.array([0.9, 1.1, 1.5, 3.0]) * hc)
    assert nc.has_cutoff.tolist() == [False, True, True, True]
    assert np.all(np.diff(nc.cutoff_frequency_hz[1:]) > 0)
    assert nc.to_dict()[0]["cutoff_frequency_hz"] is None


@pytest.mark.parametrize("w", [0.01, 0.1, 1.0])
def test_vanishing_viscosity_recovers_inviscid_root_at_fixed_frequency(w):
    c = BEADS_29.coeffs
    k0 = T.spatial_branch(np.array([w]), froude=1.02, a=c.a, b=c.b, inv_re=0.0)[0]
    errs = [abs(T.spatial_branch(np.array([w]), froude=1.02, a=c.a, b=c.b, inv_re=e)[0] - k0)
            for e in (1e-2, 1e-4, 1e-6, 1e-9, 1e-13)]
    assert errs[-1] < 1e-10 * abs(k0)
    # singular perturbation, regular at fixed w: the error falls linearly with 1/Re
    assert errs[1] / errs[2] == pytest.approx(100.0, rel=0.05)


# ----------------------------------------------------------------------------- stiff and extreme cases
@pytest.mark.parametrize("model", ["inviscid", "viscous"])
def test_froude_one_is_regular(model):
    f = np.array([0.5, 2.0, 8.0, 50.0])
    out = []
    for F in (1.0 - 1e-12, 1.0, 1.0 + 1e-12):
        c = T.dispersion(T.flow_state(GLASS_BEADS, 29.0, froude=F, model=model), f)
        assert np.all(np.isfinite(c.sigma_per_m)) and np.all(np.isfinite(c.phase_velocity_m_s))
        out.append((c.sigma_per_m, c.phase_velocity_m_s))
    for s, v in out[::2]:
        np.testing.assert_allclose(s, out[1][0], rtol=1e-8)
        np.testing.assert_allclose(v, out[1][1], rtol=1e-8)


def _brute_force_branch(coeffs_at, w, k_start):
    """Independent reference: np.roots at every point of a dense grid, nearest root to the previous one."""
    ks, prev = [], k_start
    for wi in w:
        r = np.roots(coeffs_at(wi))
        prev = r[np.argmin(np.abs(r - prev))]
        ks.append(prev)
    return np.array(ks)


CASES = [
    (GLASS_BEADS, 29.0, 1.02, 1.0), (GLASS_BEADS, 29.0, 1.0, 1.0), (GLASS_BEADS, 29.0, 0.3, 1.0),
    (GLASS_BEADS, 29.0, 3.0, 1.25), (GLASS_BEADS, 20.9 + 1e-3, 1.02, 1.0), (GLASS_BEADS, 32.76 - 1e-3, 1.02, 1.0),
    (SAND, 35.0, 0.5, 1.0), (SAND, 27.0 + 1e-3, 0.5, 1.0),
]


@pytest.mark.parametrize("model", ["inviscid", "viscous"])
@pytest.mark.parametrize("mat,theta,F,alpha", CASES)
def test_branch_is_followed_from_1e_minus_8_to_1e4(mat, theta, F, alpha, model):
    st = T.flow_state(mat, theta, froude=F, alpha=alpha, model=model)
    a, b, ir = st.coeffs.a, st.coeffs.b, st.inv_reynolds
    w = np.geomspace(1e-8, 1e4, 3000)
    k = T.spatial_branch(w, froude=F, a=a, b=b, alpha=alpha, inv_re=ir)
    assert np.all(np.isfinite(k))
    # every value is a root of the dispersion relation ...
    c = T.spatial_polynomial(w, froude=F, a=a, b=b, alpha=alpha, inv_re=ir)
    if ir == 0:
        c = c[:, 1:]
    res = sum(c[:, j] * k ** (c.shape[1] - 1 - j) for j in range(c.shape[1]))
    scale = sum(np.abs(c[:, j] * k ** (c.shape[1] - 1 - j)) for j in range(c.shape[1]))
    assert np.max(np.abs(res) / scale) < 1e-10
    # ... and the same branch as a dense brute-force continuation from k = w/c0
    wd = np.geomspace(1e-8, 1e4, 6000)
    ref = _brute_force_branch(lambda x: T.spatial_polynomial(x, froude=F, a=a, b=b, alpha=alpha, inv_re=ir)
                              [1 if ir == 0 else 0:], wd, wd[0] / st.coeffs.c0)
    kd = T.spatial_branch(wd, froude=F, a=a, b=b, alpha=alpha, inv_re=ir)
    np.testing.assert_allclose(kd, ref, rtol=1e-6)
    # the small-w limit is the kinematic wave
    assert k[0] == pytest.approx(w[0] / st.coeffs.c0, rel=1e-5)


@pytest.mark.parametrize("theta", [20.9 + 1e-6, 32.76 - 1e-6])
def test_angles_at_the_edges_of_the_flowing_range(theta):
    st = T.flow_state(GLASS_BEADS, theta, froude=1.02)
    c = T.dispersion(st, np.array([0.01, 0.1, 1.0, 10.0]))
    assert np.all(np.isfinite(c.sigma_per_m)) and np.all(np.isfinite(c.phase_velocity_m_s))
    fc = T.cutoff_frequency_hz(st)
    assert fc is not None and math.isfinite(fc) and fc > 0


def test_temporal_branch_is_consistent_with_the_spatial_one():
    c = BEADS_29.coeffs
    ir = BEADS_29.inv_reynolds
    k = np.geomspace(1e-6, 10, 200)
    w = T.temporal_branch(k, froude=1.02, a=c.a, b=c.b, inv_re=ir)
    assert w[0] == pytest.approx(c.c0 * k[0], rel=1e-5)
    # at the neutral wavenumber the temporal growth rate vanishes, and the frequency is the cutoff
    fc = T.cutoff_frequency_hz(BEADS_29)
    wc = 2 * math.pi * fc * BEADS_29.time_scale_s
    kc = T.spatial_branch(np.array([wc]), froude=1.02, a=c.a, b=c.b, inv_re=ir)[0]
    wt = T.temporal_branch(np.array([kc.real]), froude=1.02, a=c.a, b=c.b, inv_re=ir)[0]
    assert abs(wt.imag) < 1e-9 and wt.real == pytest.approx(wc, rel=1e-9)
    # unstable long waves grow in time; stable ones decay
    assert w[10].imag > 0
    st = T.flow_state(GLASS_BEADS, 29.0, froude=0.5)
    ws = T.temporal_branch(k[:50], froude=0.5, a=st.coeffs.a, b=st.coeffs.b, inv_re=st.inv_reynolds)
    assert np.all(ws.imag < 0)


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs,pattern", [
    ({"theta_deg": 29.0, "froude": 1.0, "alpha": 0.9}, r"alpha=0.9 must be >= 1"),
    ({"theta_deg": 29.0, "froude": 0.0}, r"froude=0.0 must be positive"),
    ({"theta_deg": 29.0, "froude": -1.0}, r"froude=-1.0 must be positive"),
    ({"theta_deg": 19.0, "froude": 1.0}, r"theta_deg=19 .*below delta1=20.90.*\(20.90, 32.76\)"),
    ({"theta_deg": 33.0, "froude": 1.0}, r"theta_deg=33 .*above delta2=32.76.*\(20.90, 32.76\)"),
    ({"theta_deg": 29.0, "h_m": 0.3e-3}, r"h_m=0.0003 .*thinnest flowing layer 0.000426"),
])
def test_domain_errors_name_value_and_range(kwargs, pattern):
    with pytest.raises(PhysicsDomainError, match=pattern):
        T.flow_state(GLASS_BEADS, **kwargs)


def test_negative_frequency_is_refused():
    with pytest.raises(PhysicsDomainError, match=r"frequency_hz=-1 is negative"):
        T.dispersion(BEADS_29, [1.0, -1.0])


def test_measured_base_state_uses_measured_froude():
    # the paper's run: h = 5.3 mm, u = 21.7 cm/s at 29 deg gives F = 1.02 (docs/physics.md)
    st = T.flow_state(GLASS_BEADS, 29.0, h_m=5.3e-3, u_m_s=0.217)
    assert st.froude == pytest.approx(1.02, abs=0.01)
    assert st.h_m == 5.3e-3 and st.u_m_s == 0.217
