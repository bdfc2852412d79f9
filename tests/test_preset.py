"""The fitted preset silica-0.76um-fitted (docs/calibration.md; its values are fitted, not the
paper's): its derived constants against closed forms, and its grain pair against an independent
integration of Eq. 1 (scipy's adaptive DOP853, not the kernel's velocity Verlet)."""
import math

import pytest
from scipy.integrate import solve_ivp

from dustcollide.kernel.pair import capture_velocity, grain_grain, grain_grain_1d
from dustcollide.schemas import MATERIAL_PRESETS, Material
from dustcollide.schemas.campaign import CampaignSpec

FITTED = MATERIAL_PRESETS["silica-0.76um-fitted"]
T5 = [(2.0, 0.481), (5.0, 0.442), (10.0, 0.399), (20.0, 0.351)]  # docs/model.md §8, the default


def test_only_the_two_fitted_constants_differ_from_the_default():
    default = Material().model_dump()
    fitted = FITTED.model_dump()
    differ = {k for k in default if default[k] != fitted[k]}
    assert differ == {"name", "normal_damping", "rolling_critical_displacement"}
    # the elastic and adhesive constants are the paper's, so δ_eq is its 3.01 Å
    assert FITTED.equilibrium_overlap == pytest.approx(3.0107e-10, rel=2e-5)


def test_derived_constants_of_the_fitted_values():
    m = FITTED
    # A = τ_v Y/(1−ν²) (docs/model.md §3.2): the fitted A is a viscoelastic time of 1.0 ns,
    # twice the default's 0.5 ns
    tau_v = m.normal_damping * (1 - m.poisson_ratio**2) / m.youngs_modulus
    assert tau_v == pytest.approx(1.0e-9, rel=2e-3)
    # ξ_r,crit = 3.2 nm as the rolling force of two grains, F_roll = M_r,crit / r = 6πγξ_r,crit
    # (Heim et al. 1999's relation), 1.51 nN
    f_roll = m.rolling_critical_torque / m.radius
    assert f_roll == pytest.approx(6 * math.pi * 0.025 * 3.2e-9, rel=1e-9)
    assert f_roll == pytest.approx(1.508e-9, rel=1e-3)
    # four times the default's rolling limit (8 Å); the rolling stiffness k_r = 12πγ is unchanged
    assert m.rolling_critical_torque == pytest.approx(4 * Material().rolling_critical_torque, rel=1e-12)
    assert m.rolling_stiffness == pytest.approx(12 * math.pi * 0.025, rel=1e-12)


def test_a_campaign_names_it_as_a_preset():
    spec = CampaignSpec.model_validate({
        "name": "p", "material": {"preset": "silica-0.76um-fitted"},
        "aggregates": {"n_grains": 100}, "geometries": ["sph-sph"], "velocities": [5.0]})
    assert spec.material.material() == FITTED


def _restitution_ode(m: Material, v: float):
    """Eq. 1 for the overlap δ of the head-on pair, μ δ'' = −F_n (repulsive F_n > 0), from touching at δ' = v
    until δ returns to 0 (restitution −δ'/v) or 200 ns have passed (captured: None)."""
    kn, fadh, A, reff, mu = (m.hertz_constant, m.adhesion_force, m.normal_damping,
                             m.reduced_radius, m.reduced_mass)

    def rhs(t, y):
        d, u = y
        dp = max(d, 0.0)
        return [u, -(kn * dp**1.5 - fadh + A * math.sqrt(reff * dp) * u) / mu]  # damping opposes δ'

    def out(t, y):
        return y[0]
    out.terminal, out.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 200e-9), [0.0, v], method="DOP853", events=out, rtol=1e-10,
                    atol=[1e-16, 1e-10], first_step=1e-13, max_step=2e-11)
    hits = [(t, y) for t, y in zip(sol.t_events[0], sol.y_events[0]) if t > 1e-12]
    return (-hits[0][1][1] / v, hits[0][0]) if hits else (None, math.inf)


@pytest.mark.parametrize("v", [2.0, 5.0, 10.0, 20.0])
def test_pair_restitution_against_an_independent_integration(v):
    # the reference first reproduces the default's table (docs/model.md §8 T5)
    assert _restitution_ode(Material(), v)[0] == pytest.approx(dict(T5)[v], abs=0.002)
    ref, _ = _restitution_ode(FITTED, v)
    res = grain_grain(FITTED, v)  # the 3-D kernel at Δt = 50 ps
    assert not res.stuck and ref is not None
    assert res.restitution == pytest.approx(ref, abs=0.005)
    # a third of the default's or less: the fitted pair is far more dissipative
    assert res.restitution < 0.45 * grain_grain(Material(), v).restitution


def test_pair_capture_velocity_and_contact_time():
    # converged in Δt (the 1-D integration at 5 ps; docs/model.md §8 T6 gives 0.712 for A = 55.6)
    v_stick = capture_velocity(lambda v: grain_grain_1d(FITTED, v, dt=5e-12), 0.05, 1.5)
    assert v_stick == pytest.approx(0.712, abs=0.005)
    assert _restitution_ode(FITTED, 0.95 * v_stick)[0] is None  # captured just below
    assert _restitution_ode(FITTED, 1.05 * v_stick)[0] is not None  # and bounces just above
    _, t_c = _restitution_ode(FITTED, 1.0)
    assert grain_grain(FITTED, 1.0).contact_time == pytest.approx(t_c, rel=0.02)
    assert t_c == pytest.approx(6.6e-9, rel=0.05)
