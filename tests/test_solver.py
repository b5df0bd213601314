"""The nonlinear finite-volume solver (granchute.chute.solver): balance, order, linear regime, arrest, limits."""

import math

import numpy as np
import pytest

from granchute.chute import forcing as fz
from granchute.chute.friction import FrictionLaw
from granchute.chute.linear import propagate
from granchute.chute.solver import (
    INTEGRATORS,
    LIMITERS,
    SOLVERS,
    DischargeInflow,
    ModeInflow,
    Problem,
    SolverConfig,
    _friction_step,
    numba_available,
    solve,
)
from granchute.errors import NumericalError, OptionError, PhysicsDomainError
from granchute.materials import GLASS_BEADS, SAND
from granchute.theory import dispersion, flow_state, temporal_branch

BACKENDS = ["numpy", "numba"] if numba_available() else ["numpy"]


def fit(t, y, f):
    """Complex amplitude C of the component at f: y ~ m + Re[C exp(-i 2 pi f t)] (least squares)."""
    A = np.stack([np.ones_like(t), np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)], axis=1)
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    return c[1] + 1j * c[2]


def sine_ic(state, n, L, eps, modes=1):
    """Exact cell averages of h0 (1 + eps sin(2 pi m x / L)), q = h u0."""
    x = (np.arange(n) + 0.5) * L / n
    k = 2 * np.pi * modes / L
    dx = L / n
    h = state.h_m * (1 + eps * (np.cos(k * (x - dx / 2)) - np.cos(k * (x + dx / 2))) / (k * dx))
    return h, h * state.u_m_s


# ----------------------------------------------------------------------------- well-balanced
@pytest.mark.parametrize(("material", "theta", "F"), [(GLASS_BEADS, 29.0, 1.02), (SAND, 35.0, 0.5)])
@pytest.mark.parametrize("boundary", ["periodic", "open"])
def test_steady_uniform_flow_stays_uniform_to_round_off(material, theta, F, boundary):
    st = flow_state(material, theta, froude=F, model="viscous")
    pb = Problem.from_state(material, st, boundary=boundary, sponge_length_m=0.2 if boundary == "open" else 0.0)
    sol = solve(pb, n_cells=400, length_m=1.0, t_end_s=10.0, probe_x_m=[0.1, 0.5], output_fs_hz=50,
                store_final=True)
    assert sol.t_s[-1] == pytest.approx(10.0)
    assert np.max(np.abs(sol.final_h_m / st.h_m - 1)) < 1e-13
    assert np.max(np.abs(sol.final_q_m2_s / (st.h_m * st.u_m_s) - 1)) < 1e-13
    assert np.max(np.abs(sol.h_m / st.h_m - 1)) < 1e-13
    assert sol.mass_balance_error < 1e-13


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_numba_and_numpy_backends_agree():
    st = flow_state(SAND, 35.0, froude=0.5, model="viscous")
    h, q = sine_ic(st, 300, 0.3, 0.3)
    q[:60] = 0.0  # a region at rest: the static branch
    out = {}
    for be in ("numpy", "numba"):
        pb = Problem.from_state(SAND, st, boundary="periodic")
        out[be] = solve(pb, n_cells=300, length_m=0.3, t_end_s=0.5, probe_x_m=[0.05], output_fs_hz=100,
                        initial=(h, q), store_final=True, config=SolverConfig(backend=be))
    np.testing.assert_allclose(out["numba"].final_h_m, out["numpy"].final_h_m, rtol=1e-11, atol=0)
    np.testing.assert_allclose(out["numba"].final_q_m2_s, out["numpy"].final_q_m2_s, rtol=1e-9, atol=1e-14)
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    inlet = fz.InletSignal(periodic=fz.air_jet(4.0, 2e-4))
    for be in ("numpy", "numba"):
        pb = Problem.from_state(GLASS_BEADS, st, boundary="open", inflow=ModeInflow(st, inlet, 1e-3),
                                sponge_length_m=0.1)
        out[be] = solve(pb, n_cells=300, length_m=0.3, t_end_s=0.8, probe_x_m=[0.1], output_fs_hz=100,
                        config=SolverConfig(backend=be))
    np.testing.assert_allclose(out["numba"].h_m, out["numpy"].h_m, rtol=1e-12)
    assert out["numba"].mass_balance_error < 1e-12


# ----------------------------------------------------------------------------- order
@pytest.mark.parametrize("limiter", LIMITERS)
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_observed_order_on_a_smooth_problem_is_at_least_1_8(limiter, integrator):
    """Beads, 29 deg, F = 1.02, viscous: a 5% sine in a 1 m box, 1 s; 4 grids, L1 differences of cell means."""
    if limiter == "minmod":
        pytest.skip("minmod clips every extremum to first order; it is offered for robustness, not order")
    config = SolverConfig(limiter=limiter, integrator=integrator)
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    res = {}
    for n in (100, 200, 400, 800):
        h, q = sine_ic(st, n, 1.0, 0.05)
        sol = solve(Problem.from_state(GLASS_BEADS, st, boundary="periodic"), n_cells=n, length_m=1.0, t_end_s=1.0,
                    probe_x_m=[0.5], output_fs_hz=10, initial=(h, q), store_final=True, config=config)
        res[n] = sol.final_h_m
    e = [np.mean(np.abs(res[n] - res[2 * n].reshape(-1, 2).mean(axis=1))) for n in (100, 200)]
    e.append(np.mean(np.abs(res[400] - res[800].reshape(-1, 2).mean(axis=1))))
    orders = [math.log2(e[i] / e[i + 1]) for i in range(2)]
    assert min(orders) >= 1.8, orders


# ----------------------------------------------------------------------------- linear regime
@pytest.mark.slow
@pytest.mark.parametrize("f_hz", [2.0, 5.0, 10.0])
def test_linear_regime_matches_theory_and_the_linear_propagator(f_hz):
    """0.01 mm forcing, beads 29 deg, F = 1.02, viscous model (issue 5, "Linear regime").

    The solver's response splits into its odd part in the forcing amplitude A, (h(A) - h(-A))/2, which
    holds the linear response, and its even part, the second harmonic and mean-flow change that the
    quadratic terms make. Kinematic waves hardly disperse, so the second harmonic grows near-resonantly:
    at 0.01 mm it is ~7% of the wave at 0.66 m (2 and 5 Hz). The linear propagator must match the odd
    part at 0.01 mm and the full traces at 0.001 mm, and the even part must scale as A^2.
    """
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    th = dispersion(st, [f_hz])
    x = np.array([0.06, 0.16, 0.66])
    dx, L, T0, T = 4e-4, 1.0, 3.5, 5.5
    runs = {}
    for amp in (1e-5, -1e-5, 1e-6, -1e-6):
        s0 = fz.sine(f_hz, abs(amp))
        inlet = fz.InletSignal(periodic=fz.HarmonicSignal(s0.frequency_hz, math.copysign(1, amp) * s0.coefficients_m,
                                                          s0.waveform))
        pb = Problem.from_state(GLASS_BEADS, st, boundary="open", inflow=ModeInflow(st, inlet, dx),
                                sponge_length_m=0.3)
        sol = solve(pb, n_cells=round(L / dx), length_m=L, t_end_s=T, probe_x_m=x, output_fs_hz=400,
                    t_output_start_s=T0)
        assert sol.mass_balance_error < 1e-10
        runs[amp] = (sol.t_s, sol.h_m - st.h_m, propagate(inlet, st, x, sol.t_s))
    t, dh, lin = runs[1e-5]
    C = np.array([fit(t, d, f_hz) for d in dh])
    Cl = np.array([fit(t, d, f_hz) for d in lin])
    # sigma and v_phi from the solver's probe traces (far pair; cycle count from the theory)
    dxp = x[2] - x[0]
    sigma = math.log(abs(C[2]) / abs(C[0])) / dxp
    dphi = (np.angle(C[2]) - np.angle(C[0])) % (2 * math.pi)
    dphi += 2 * math.pi * round((th.k_per_m.real[0] * dxp - dphi) / (2 * math.pi))
    v_phi = 2 * math.pi * f_hz * dxp / dphi
    s_th, v_th = th.sigma_per_m[0], th.phase_velocity_m_s[0]
    assert abs(sigma - s_th) <= max(0.03 * abs(s_th), 0.02), (sigma, s_th)
    assert v_phi == pytest.approx(v_th, rel=5e-3)
    # propagator vs solver: the forced component at every probe within 2% of its amplitude
    assert np.all(np.abs(C - Cl) <= 0.02 * np.abs(Cl)), np.abs(C / Cl - 1)
    even = {}
    for a in (1e-5, 1e-6):
        (_, hp, lin), (_, hm, _) = runs[a], runs[-a]
        odd, even[a] = 0.5 * (hp - hm), 0.5 * (hp + hm)
        amp = np.abs(lin).max(axis=1)
        # the solver's linear response, whole traces, within 2% of the amplitude at every probe
        assert np.all(np.abs(odd - lin).max(axis=1) <= 0.02 * amp), np.abs(odd - lin).max(axis=1) / amp
    # at 0.001 mm the full traces agree within 2% ...
    t, dh, lin = runs[1e-6]
    amp = np.abs(lin).max(axis=1)
    assert np.all(np.abs(dh - lin).max(axis=1) <= 0.02 * amp), np.abs(dh - lin).max(axis=1) / amp
    # ... and what the full traces add at 0.01 mm is quadratic in A: 10x the amplitude, 100x the even part
    ratio = np.abs(even[1e-5]).max(axis=1) / np.abs(even[1e-6]).max(axis=1)
    np.testing.assert_allclose(ratio, 100.0, rtol=0.03)  # measured 98.5-100.0


# ----------------------------------------------------------------------------- nonlinear regime
@pytest.mark.slow
@pytest.mark.parametrize("F", [0.3, 0.6])
def test_sand_forms_saturated_roll_waves_in_a_periodic_box(F):
    st = flow_state(SAND, 35.0, froude=F, model="viscous")
    n, L = 500, 0.5
    h, q = sine_ic(st, n, L, 0.05)
    slope0 = np.abs(np.diff(h)).max() / (L / n)
    pb = Problem.from_state(SAND, st, boundary="periodic")
    hist = []
    mass0 = h.sum()
    for _ in range(6):
        sol = solve(pb, n_cells=n, length_m=L, t_end_s=5.0, probe_x_m=[0.0, 0.25], output_fs_hz=200,
                    initial=(h, q), store_final=True)
        h, q = sol.final_h_m, sol.final_q_m2_s
        assert np.all(np.isfinite(h)) and np.all(np.isfinite(q)) and np.all(sol.h_m >= 0)
        assert sol.min_h_m >= 0
        assert sol.mass_balance_error < 1e-10
        hist.append((h.max() - h.min()) / st.h_m)
    assert abs(h.sum() / mass0 - 1) < 1e-10
    assert hist[0] > 0.5  # it grew from a 10% peak-to-peak perturbation ...
    assert abs(hist[-1] / hist[-2] - 1) < 0.01 and abs(hist[-2] / hist[-3] - 1) < 0.01  # ... and saturated
    slope = np.abs(np.diff(h)).max() / (L / n)
    assert slope > 20 * slope0  # fronts steepen into bores
    dh = np.diff(np.concatenate([h, h[:1]]))
    assert -dh.min() > 5 * dh.max()  # a steep front facing downstream (h drops along +x), a long gentle back


@pytest.mark.slow
@pytest.mark.parametrize(("F", "modes"), [(0.3, 2), (0.6, 1)])
def test_sand_surges_are_separated_by_material_at_rest(F, modes):
    """The paper's conclusion (§7): the troughs thin below the slowest steady flow (F_min ~ 0.25, §6.1)
    and stop, so saturated waves become surges separated by material at rest, which stays at rest."""
    st = flow_state(SAND, 35.0, froude=F, model="viscous")
    L, n = 1.0, 500
    h, q = sine_ic(st, n, L, 0.05, modes=modes)
    sol = solve(Problem.from_state(SAND, st, boundary="periodic"), n_cells=n, length_m=L, t_end_s=15.0,
                probe_x_m=[0.0], output_fs_hz=50, initial=(h, q), store_final=True)
    hf, qf = sol.final_h_m, sol.final_q_m2_s
    rest = qf == 0.0
    assert np.all(np.isfinite(hf)) and hf.min() > 0
    assert abs(sol.mass_balance_error) < 1e-10
    assert rest.mean() > 0.15
    # one stretch at rest between each pair of surges (periodic box)
    assert np.count_nonzero(np.diff(np.r_[rest, rest[0]].astype(int)) == 1) == modes
    # surges several times the deposit, and the deposit thinner than the slowest steady flow
    h_min_flow = SAND.hstop_m(35.0) * (SAND.fr_min + SAND.gamma) / SAND.beta
    assert hf[rest].max() < h_min_flow < 0.5 * hf.max()
    law = FrictionLaw.from_material(SAND)
    assert np.all(law.mu_static(hf[rest]) > math.tan(math.radians(35.0)))


@pytest.mark.parametrize("F", [0.45, 0.6, 0.8])
def test_glass_beads_below_the_critical_froude_number_decay_at_the_theory_rate(F):
    """F_c = 2/3 for beads (alpha = 1, eq. 4.21): a temporal eigenmode decays below it, grows above it,
    at the rate Im w(k) of the theory's temporal branch (viscous model)."""
    st = flow_state(GLASS_BEADS, 29.0, froude=F, model="viscous")
    L, n, T = 0.5, 400, 4.0
    x = (np.arange(n) + 0.5) * L / n
    k = 2 * np.pi / L * st.h_m
    w = temporal_branch([k], froude=F, a=st.coeffs.a, b=st.coeffs.b, inv_re=st.inv_reynolds)[0]
    e = 2e-3 * st.h_m * np.exp(2j * np.pi * x / L)
    h = st.h_m + e.real
    q = st.h_m * st.u_m_s + (w / k * st.u_m_s * e).real  # the eigenmode: dq = (w/k) dh
    sol = solve(Problem.from_state(GLASS_BEADS, st, boundary="periodic"), n_cells=n, length_m=L, t_end_s=T,
                probe_x_m=[0.25], output_fs_hz=100, initial=(h, q), store_final=True)
    rate = math.log(abs(np.fft.rfft(sol.final_h_m)[1]) / abs(np.fft.rfft(h)[1])) / T
    rate_th = w.imag * st.u_m_s / st.h_m
    assert rate == pytest.approx(rate_th, rel=0.01)
    assert (rate < 0) == (F < 2 / 3)


# ----------------------------------------------------------------------------- static branch
@pytest.mark.parametrize(("material", "theta"), [(GLASS_BEADS, 29.0), (SAND, 35.0)])
def test_thin_layers_come_to_rest_and_stay_there(material, theta):
    """Below the thinnest steady flow the layer stops: h_stop for beads; for sand the layer of F_min
    (§6.1), 3.20 mm at 35 deg, above the velocity law's own end gamma h_stop/beta = 2.48 mm."""
    law = FrictionLaw.from_material(material)
    h_arrest = float(material.hstop_m(theta)) * (law.froude_join + material.gamma) / material.beta
    assert h_arrest >= float(material.min_flowing_thickness_m(theta))
    h = np.full(100, 0.97 * h_arrest)
    q = h * 0.05  # launched at 5 cm/s
    st = flow_state(material, theta, froude=1.0)
    pb = Problem(material=material, theta_deg=theta, base_h_m=st.h_m, base_u_m_s=st.u_m_s, boundary="periodic")
    sol = solve(pb, n_cells=100, length_m=0.1, t_end_s=3.0, probe_x_m=[0.05], output_fs_hz=10,
                initial=(h, q), store_final=True)
    assert np.all(sol.final_q_m2_s == 0.0)  # exactly at rest (Coulomb threshold)
    np.testing.assert_allclose(sol.final_h_m, h, rtol=1e-14)
    # a thicker layer keeps flowing at its steady velocity
    h2 = np.full(100, 1.5 * h_arrest)
    u2 = float(material.velocity_m_s(h2[0], theta))
    sol = solve(pb, n_cells=100, length_m=0.1, t_end_s=3.0, probe_x_m=[0.05], output_fs_hz=10,
                initial=(h2, h2 * 0.5 * u2), store_final=True)
    np.testing.assert_allclose(sol.final_q_m2_s / h2, u2, rtol=1e-3)


@pytest.mark.parametrize(("material", "theta"), [(GLASS_BEADS, 29.0), (SAND, 35.0)])
@pytest.mark.parametrize("static", [False, True])
@pytest.mark.parametrize("tau", [1e-6, 1e-3, 0.3])
def test_the_closed_form_trapezoidal_friction_step_solves_its_equation(material, theta, static, tau):
    """w = u + tau (tan theta - (mu(u) + mu(w))/2) holds to round-off on the flowing branch; speeds below
    its end Fr* sqrt(g h) are left to the bracketed backward-Euler solve (w = -1)."""
    law = FrictionLaw.from_material(material, static=static)
    tan_t = math.tan(math.radians(theta))
    h = np.linspace(1.3, 6.0, 40) * float(material.hstop_m(theta))
    u = np.asarray(material.velocity_m_s(h, theta)) * np.linspace(0.2, 3.0, 40)
    w = law.trapezoidal_speed(h, u, tau, tan_t)
    below = u < law.froude_join * np.sqrt(9.81 * h)
    assert np.all(w[below] == -1.0)
    good = w > 0
    assert good.sum() >= 25
    mu_u, _ = law.mu_and_slope(h[good], u[good])
    mu_w, _ = law.mu_and_slope(h[good], w[good])
    resid = w[good] - u[good] - tau * (tan_t - 0.5 * (mu_u + mu_w))
    assert np.all(np.abs(resid) <= 2e-15 * (np.abs(u[good]) + tau))
    # no root on the flowing branch (friction would reverse the flow): flagged for the bracketed solve
    assert law.trapezoidal_speed(h[:1], np.array([1e-3]), 10.0, 0.0)[0] == -1.0


def test_stiff_friction_sub_steps_go_to_backward_euler():
    """tau dmu/dw > 2 (a 5 um film near s0 = B): the trapezoidal rule would oscillate, so w = -1."""
    law = FrictionLaw.from_material(GLASS_BEADS, static=False)
    h = np.array([5e-6])
    u = law.beta * h / law.L_m * np.sqrt(9.81 * h)  # s0 = B, where dmu/dw peaks
    tan_t = math.tan(math.radians(29.0))
    assert law.trapezoidal_speed(h, u, 1e-2, tan_t)[0] == -1.0
    assert law.trapezoidal_speed(h, u, 1e-6, tan_t)[0] > 0.0
    q = _friction_step(h, h * u, 1e-2 / (9.81 * math.cos(math.radians(29.0))), law, gp=9.81 * math.cos(
        math.radians(29.0)), tan_t=tan_t, scheme="trapezoidal", h_dry=1e-9)
    assert np.all(np.isfinite(q)) and q[0] >= 0.0


def test_sand_at_the_papers_slowest_flow_is_accepted():
    st = flow_state(SAND, 35.0, froude=0.25)
    sol = solve(Problem.from_state(SAND, st), n_cells=50, length_m=0.05, t_end_s=0.2, probe_x_m=[0.0],
                output_fs_hz=100)
    np.testing.assert_allclose(sol.h_m, st.h_m, rtol=1e-12)  # steady: on the flowing branch, not stopped


def test_a_base_flow_slower_than_the_slowest_steady_flow_is_refused():
    st = flow_state(SAND, 35.0, froude=0.2)  # F_min ~ 0.25 (§6.1)
    with pytest.raises(PhysicsDomainError, match=r"F=0\.2 .*F_min=0\.25.*static_branch = false"):
        solve(Problem.from_state(SAND, st), n_cells=50, length_m=0.05, t_end_s=0.1, probe_x_m=[0.0],
              output_fs_hz=100)
    sol = solve(Problem.from_state(SAND, st, static_branch=False), n_cells=50, length_m=0.05, t_end_s=0.1,
                probe_x_m=[0.0], output_fs_hz=100)
    np.testing.assert_allclose(sol.h_m, st.h_m, rtol=1e-12)


def test_beads_hysteresis_between_h_stop_and_h_start():
    """Between h_stop and h_start a layer at rest stays at rest, a flowing one keeps flowing (PF 2002)."""
    theta = 29.0
    law = FrictionLaw.from_material(GLASS_BEADS)
    hs = float(GLASS_BEADS.hstop_m(theta))
    h_start = GLASS_BEADS.L_m * math.log((law.tan2 - law.tan1) / (math.tan(math.radians(theta)) - law.tan3))
    assert h_start > hs
    hmid = 0.5 * (hs + h_start)
    st = flow_state(GLASS_BEADS, theta, froude=1.0)
    pb = Problem(material=GLASS_BEADS, theta_deg=theta, base_h_m=st.h_m, base_u_m_s=st.u_m_s, boundary="periodic")
    h = np.full(50, hmid)
    rest = solve(pb, n_cells=50, length_m=0.05, t_end_s=2.0, probe_x_m=[0.0], output_fs_hz=10,
                 initial=(h, 0 * h), store_final=True)
    assert np.all(rest.final_q_m2_s == 0.0)
    u = float(GLASS_BEADS.velocity_m_s(hmid, theta))
    moving = solve(pb, n_cells=50, length_m=0.05, t_end_s=2.0, probe_x_m=[0.0], output_fs_hz=10,
                   initial=(h, h * u), store_final=True)
    np.testing.assert_allclose(moving.final_q_m2_s / h, u, rtol=1e-6)
    thick = np.full(50, 1.2 * h_start)
    start = solve(pb, n_cells=50, length_m=0.05, t_end_s=2.0, probe_x_m=[0.0], output_fs_hz=10,
                  initial=(thick, 0 * thick), store_final=True)
    assert np.all(start.final_q_m2_s > 0)  # above h_start a layer at rest starts


# ----------------------------------------------------------------------------- stiff and extreme
@pytest.mark.parametrize(("theta", "F"), [(29.0, 0.147), (29.0, 0.16), (21.0, 1.0), (32.7, 1.0), (29.0, 0.3),
                                          (29.0, 3.0)])
def test_extreme_steady_states_stay_steady(theta, F):
    """h -> h_stop (F = 0.147, 0.16 are h = 1.01, 1.1 h_stop), theta near delta1 and delta2, F from 0.3 to 3."""
    st = flow_state(GLASS_BEADS, theta, froude=F, model="viscous")
    L = 200 * st.h_m
    pb = Problem.from_state(GLASS_BEADS, st, boundary="open", sponge_length_m=0.2 * L)
    sol = solve(pb, n_cells=200, length_m=L, t_end_s=200 * st.h_m / st.u_m_s, probe_x_m=[0.5 * L],
                output_fs_hz=50 * st.u_m_s / st.h_m, store_final=True)
    assert np.max(np.abs(sol.final_h_m / st.h_m - 1)) < 1e-12


@pytest.mark.parametrize("F", [0.3, 3.0])
def test_forced_sub_and_supercritical_inflow(F):
    st = flow_state(GLASS_BEADS, 29.0, froude=F, model="viscous")
    inlet = fz.InletSignal(periodic=fz.air_jet(3.0, 0.02 * st.h_m))
    pb = Problem.from_state(GLASS_BEADS, st, boundary="open", inflow=ModeInflow(st, inlet, 1e-3), sponge_length_m=0.3)
    assert pb.inflow.supercritical == (F > 1)
    sol = solve(pb, n_cells=800, length_m=0.8, t_end_s=3.0, probe_x_m=[0.0, 0.2], output_fs_hz=200)
    assert np.all(np.isfinite(sol.h_m)) and sol.min_h_m > 0
    assert sol.mass_balance_error < 1e-10
    assert np.ptp(sol.h_m[0, sol.t_s > 1.0]) > 0.02 * st.h_m  # the forcing enters


def test_prescribed_discharge_inflow():
    st = flow_state(GLASS_BEADS, 29.0, froude=0.8, model="viscous")
    q0 = st.h_m * st.u_m_s
    pb = Problem.from_state(GLASS_BEADS, st, boundary="open", sponge_length_m=0.1,
                            inflow=DischargeInflow(lambda t: q0 * (1 + 0.1 * math.sin(2 * math.pi * 2 * t))))
    sol = solve(pb, n_cells=300, length_m=0.4, t_end_s=2.0, probe_x_m=[0.0, 0.1], output_fs_hz=100)
    assert sol.mass_balance_error < 1e-10
    assert np.ptp(sol.h_m[1, sol.t_s > 1]) > 0.02 * st.h_m


def test_viscous_limit_governs_fine_grids_and_a_step_budget_names_it():
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    pb = Problem.from_state(GLASS_BEADS, st, boundary="periodic")
    coarse = solve(pb, n_cells=100, length_m=0.1, t_end_s=0.02, probe_x_m=[0.05], output_fs_hz=1000)
    fine = solve(pb, n_cells=2000, length_m=0.1, t_end_s=0.002, probe_x_m=[0.05], output_fs_hz=1000)
    assert coarse.steps_limited_by["viscous"] == 0 and coarse.steps_limited_by["cfl"] > 0
    assert fine.steps_limited_by["viscous"] > 0 and fine.steps_limited_by["cfl"] == 0
    with pytest.raises(NumericalError, match="viscous limit.*max_steps"):
        solve(pb, n_cells=2000, length_m=0.1, t_end_s=10.0, probe_x_m=[0.05], output_fs_hz=10,
              config=SolverConfig(max_steps=10_000))
    with pytest.raises(NumericalError, match="CFL limit"):
        solve(Problem.from_state(GLASS_BEADS, flow_state(GLASS_BEADS, 29.0, froude=1.02, model="inviscid"),
                                 boundary="periodic"),
              n_cells=2000, length_m=0.1, t_end_s=10.0, probe_x_m=[0.05], output_fs_hz=10,
              config=SolverConfig(max_steps=10_000))


@pytest.mark.parametrize("theta", [20.9, 20.0, 32.76, 35.0])
def test_angles_outside_the_flowing_range_are_refused_with_the_limit_named(theta):
    with pytest.raises(PhysicsDomainError, match="delta1|delta2"):
        flow_state(GLASS_BEADS, theta, froude=1.0, model="viscous")


def test_layers_below_the_thinnest_flowing_one_are_refused_as_a_base_state():
    with pytest.raises(PhysicsDomainError, match="thinnest flowing layer"):
        flow_state(GLASS_BEADS, 29.0, h_m=0.99 * float(GLASS_BEADS.hstop_m(29.0)), model="viscous")
    with pytest.raises(PhysicsDomainError, match="thinnest flowing layer"):
        flow_state(SAND, 35.0, h_m=1.0 * float(SAND.min_flowing_thickness_m(35.0)), model="viscous")


# ----------------------------------------------------------------------------- probes only, registry, input
def test_probes_record_series_only():
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    h, q = sine_ic(st, 200, 0.2, 0.01)
    sol = solve(Problem.from_state(GLASS_BEADS, st, boundary="periodic"), n_cells=200, length_m=0.2, t_end_s=0.5,
                probe_x_m=[0.05, 0.15], output_fs_hz=100, initial=(h, q))
    assert sol.h_m.shape == (2, 51)
    assert sol.final_h_m is None and sol.x_m is None
    assert "muscl-hll" in SOLVERS


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"config": SolverConfig}, None),
    ({"probe_x_m": [2.0]}, "probe_x_m"),
    ({"n_cells": 2}, "n_cells"),
    ({"t_end_s": -1.0}, "t_end_s"),
])
def test_bad_solver_input(kwargs, match):
    st = flow_state(GLASS_BEADS, 29.0, froude=1.02, model="viscous")
    if match is None:
        for bad in ({"cfl": 0.9}, {"viscous_safety": 2.0}):
            with pytest.raises(PhysicsDomainError):
                SolverConfig(**bad)
        for bad, name in (({"limiter": "superbee"}, "limiter"), ({"integrator": "euler"}, "integrator"),
                          ({"friction_scheme": "explicit"}, "friction_scheme"), ({"backend": "cuda"}, "backend")):
            with pytest.raises(OptionError, match=name):
                SolverConfig(**bad)
        with pytest.raises(OptionError, match="boundary"):
            solve(Problem.from_state(GLASS_BEADS, st, boundary="closed"), n_cells=100, length_m=1.0, t_end_s=0.1,
                  probe_x_m=[0.5], output_fs_hz=10.0)
        return
    args = {"n_cells": 100, "length_m": 1.0, "t_end_s": 0.1, "probe_x_m": [0.5], "output_fs_hz": 10.0} | kwargs
    with pytest.raises(PhysicsDomainError, match=match):
        solve(Problem.from_state(GLASS_BEADS, st), **args)
    with pytest.raises(PhysicsDomainError, match="sponge"):
        solve(Problem.from_state(GLASS_BEADS, st, boundary="open", sponge_length_m=0.5), n_cells=100, length_m=1.0,
              t_end_s=0.1, probe_x_m=[0.9], output_fs_hz=10)
    with pytest.raises(PhysicsDomainError, match="ill-posed"):
        solve(Problem(material=GLASS_BEADS, theta_deg=29.0, base_h_m=st.h_m, base_u_m_s=st.u_m_s, nu_m32_s=-1.0),
              n_cells=100, length_m=1.0, t_end_s=0.1, probe_x_m=[0.5], output_fs_hz=10)
