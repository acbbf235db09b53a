"""The simulator's disturbance and actuator models, each against its signature."""

from dataclasses import replace

import numpy as np
import pytest

from wmrtrack.sim.plant import PlantParams
from wmrtrack.scenario import list_scenarios, load_scenario
from wmrtrack.sim.actuators import DcMotor
from wmrtrack.sim.disturbances import OmniRollers, UnevenGround
from wmrtrack.sim.plant import PlantArrays

P = PlantArrays.of([PlantParams()])


def state(x=1.0, y=1.0, theta=0.0, v=0.0, omega=0.0, s=0.0):
    return np.array([[x], [y], [theta], [v], [omega], [0.0], [0.0], [s]], float)


def test_roller_disturbance_frequency_is_20_times_caster_revolutions():
    """At ground speed v the caster turns v / (2 pi r_c) times a second; its 20 rollers
    put the spectral peak of d_v at 20 v / (2 pi r_c) Hz."""
    m = OmniRollers()
    v, fs = 0.4, 2000.0
    t = np.arange(0, 4.0, 1 / fs)
    dv = np.array([m(tt, state(v=v, s=v * tt), P)[0][0] for tt in t])
    spectrum = np.abs(np.fft.rfft(dv))
    f = np.fft.rfftfreq(len(dv), 1 / fs)
    expected = 20 * v / (2 * np.pi * m.r_caster)
    assert f[np.argmax(spectrum[1:]) + 1] == pytest.approx(expected, abs=fs / len(dv))
    assert np.max(np.abs(dv)) == pytest.approx(m.amp_v, rel=1e-3)


def test_caster_distance_is_integrated_by_the_plant():
    sc = load_scenario("field")
    from wmrtrack.sim.plant import Plant
    plant = Plant([sc.plant], np.array([[0.0], [0.0], [0.0], [0.5], [0.0]]), sc.actuator, (), sc.substeps)
    for k in range(100):
        plant.advance(k, 0.01, {"tauL": np.zeros(1), "tauR": np.zeros(1), "dutyL": np.zeros(1),
                                "dutyR": np.zeros(1)})
    # coasting at 0.5 m/s against the motors' back-EMF: the caster rolled as far as the robot
    assert plant.state[7][0] == pytest.approx(plant.state[0][0], rel=1e-9)


def test_uneven_ground_heights_and_uphill_deceleration():
    g = UnevenGround(seed=5, bumps=1, area=4.0)
    h = abs(g._h[0])
    assert 0.01 <= h <= 0.03
    cx, cy = g._c[0]
    sign = np.sign(g._h[0])
    # driving towards the centre of a bump (sign +) climbs: decelerates; a dip accelerates
    st = state(x=cx - 0.15, y=cy, theta=0.0, v=0.0)
    d_v, d_w = g(0.0, st, P)
    assert np.sign(d_v[0]) == -sign and abs(d_v[0]) > 0.05
    # the two wheels at the same height: no yaw couple on the bump's axis
    assert abs(d_w[0]) < 1e-9
    # off the axis the wheels tilt differently: a yaw couple appears
    assert abs(g(0.0, state(x=cx - 0.1, y=cy + 0.1), P)[1][0]) > 1e-3
    # the field over the area stays within the bumps' heights (they rarely overlap)
    field = UnevenGround(seed=7)
    xs, ys = np.meshgrid(np.linspace(0, 8, 200), np.linspace(0, 8, 200))
    assert np.max(np.abs(field.height(xs, ys))) < 2 * field.h_max


def test_dc_motor_stall_torque_free_speed_dead_band_and_saturation():
    m = DcMotor()
    cmd = lambda d: {"dutyL": np.array([d]), "dutyR": np.array([d])}   # noqa: E731
    tl, _ = m(0.0, state(v=0.0), cmd(1.0), P)
    assert tl[0] == pytest.approx(m.stall_torque) and m.stall_torque == pytest.approx(3.348)
    assert m(0.0, state(v=0.0), cmd(1.7), P)[0][0] == pytest.approx(m.stall_torque)    # |duty| <= 1
    assert m(0.0, state(v=0.0), cmd(0.04), P)[0][0] == 0.0                             # dead band
    free = m.V_batt / (m.ke * m.N) * P.r[0]                                             # m/s
    assert m(0.0, state(v=free), cmd(1.0), P)[0][0] == pytest.approx(0.0, abs=1e-12)
    half = m(0.0, state(v=free / 2), cmd(1.0), P)[0][0]
    assert half == pytest.approx(m.stall_torque / 2)


def test_wheel_slip_takes_traction_with_speed():
    m = replace(DcMotor(), slip_max=0.4, slip_speed=0.5)
    cmd = {"dutyL": np.array([1.0]), "dutyR": np.array([1.0])}
    t0 = m(0.0, state(v=0.0), cmd, P)[0][0]
    assert t0 == pytest.approx(m.stall_torque)                 # no slip at standstill
    v = 0.5
    ideal = DcMotor()(0.0, state(v=v), cmd, P)[0][0]
    assert m(0.0, state(v=v), cmd, P)[0][0] == pytest.approx(ideal * (1 - 0.4 * 0.5))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["field", "figure8", "square", "line-bumps"])
def test_evaluation_scenarios_load_and_hold_the_robot_on_track(name):
    from wmrtrack.analysis.metrics import run_metrics
    from wmrtrack.analysis.runio import with_mode_names
    from wmrtrack.harness.closed_loop import run
    sc = load_scenario(name)
    # the C core (the float32 golden model bit for bit) on the C plant: the test is about the scenarios
    m = run_metrics(with_mode_names(run(sc, "c", steps=min(sc.steps, 1500), plant_backend="c").robot(0)))
    assert m["final_mode"] == "RUN", m["fault"]
    assert m["true_xe_std"] < 0.3 and m["true_ye_std"] < 0.3


def test_scenario_list_has_the_evaluation_scenarios():
    assert {"field", "figure8", "square", "line-bumps"} <= {sc.name for sc in list_scenarios()}
