"""Energy and cost of transport of hand-computed power traces; the nominal stances and the creep gait."""
import numpy as np
import pytest

from footfall.estimation.energy import EnergyMeter, Motor, cot, cot_report, power
from footfall.planning import stance as st

PEG = Motor(kt=0.217, resistance=2.28, gear_ratio=25.0)
TAU_1A = 25.0 * 0.217  # joint torque giving 1 A in Pegasus' motor


def _trace(n, tau0, dq0, motors=(0,)):
    tau = np.zeros((n, 12))
    dq = np.zeros((n, 12))
    for m in motors:
        tau[:, m] = tau0
        dq[:, m] = dq0
    return tau, dq


def test_power_of_one_amp():
    j, m = power(np.r_[TAU_1A, np.zeros(11)], np.r_[2.0, np.zeros(11)], PEG)
    assert j == pytest.approx(2.28)  # 1 A^2 * 2.28 ohm
    assert m == pytest.approx(TAU_1A * 2.0)  # kt I omega_motor = 0.217 * 1 * 25 * 2 = 10.85 W
    assert m == pytest.approx(10.85)


def test_negative_power_modes():
    tau = np.r_[TAU_1A, TAU_1A, np.zeros(10)]
    dq = np.r_[2.0, -1.0, np.zeros(10)]  # motor 0 drives (+10.85 W), motor 1 brakes (-5.425 W)
    j = {k: power(tau, dq, PEG, k) for k in ("clip", "bus", "regen", "abs")}
    assert all(v[0] == pytest.approx(4.56) for v in j.values())
    assert j["clip"][1] == pytest.approx(10.85)
    assert j["bus"][1] == pytest.approx(10.85 - 5.425)
    assert j["regen"][1] == pytest.approx(10.85 - 5.425)
    assert j["abs"][1] == pytest.approx(10.85 + 5.425)
    tau2, dq2 = np.r_[TAU_1A, np.zeros(11)], np.r_[-3.0, np.zeros(11)]
    assert power(tau2, dq2, PEG, "bus")[1] == 0.0
    assert power(tau2, dq2, PEG, "regen")[1] == pytest.approx(-16.275)
    with pytest.raises(ValueError, match="negative power mode"):
        power(tau, dq, PEG, "free")


def test_meter_cot_of_known_trace():
    mass = 35.2
    meter = EnergyMeter(PEG, mass, dt=1e-3, block=300)  # blocks not aligned with the cycles
    tau, dq = _trace(500, 0.0, 0.0)
    tau[0, 0] = TAU_1A  # one sample at 1 A before the first cycle: 2.28 mJ, in no cycle
    for k in range(500):
        meter.add(tau[k], dq[k])
    meter.mark_cycle([0.0, 0.0])
    # cycle 1: 1 s at 1 A, 2 rad/s on one motor -> 2.28 + 10.85 = 13.13 J over 0.1 m
    tau, dq = _trace(1000, TAU_1A, 2.0)
    for k in range(1000):
        meter.add(tau[k], dq[k])
    meter.mark_cycle([0.1, 0.0])
    # cycle 2: 2 s at 2 A on two motors, braking (dq < 0): Joule only 2 * 4 * 2.28 * 2 s = 36.48 J
    tau, dq = _trace(2000, 2 * TAU_1A, -1.0, motors=(3, 7))
    for k in range(2000):
        meter.add(tau[k], dq[k])
    r = meter.report(position=[0.1, 0.3])
    g = 9.81
    assert r["cycles"] == 2
    assert r["energy_per_cycle"] == pytest.approx([13.13, 36.48])
    assert r["distance_per_cycle"] == pytest.approx([0.1, 0.3])
    c1, c2 = 13.13 / (mass * g * 0.1), 36.48 / (mass * g * 0.3)
    assert r["per_cycle"] == pytest.approx([c1, c2])
    assert c1 == pytest.approx(0.38024, rel=1e-4)
    assert r["average"] == pytest.approx((13.13 + 36.48) / (mass * g * 0.4))
    assert r["mean_of_cycles"] == pytest.approx((c1 + c2) / 2)
    assert r["energy_before_first_cycle"] == pytest.approx(2.28e-3)
    assert r["mechanical_per_cycle"] == pytest.approx([10.85, 0.0])
    assert meter.energy == pytest.approx(13.13 + 36.48 + 2.28e-3)


def test_cot_edge_cases():
    assert cot(10.0, 35.2, 0.0) is None
    r = cot_report([5.0, 5.0], [0.0, 0.2], 10.0)
    assert r["per_cycle"][0] is None and r["per_cycle"][1] == pytest.approx(5.0 / (10 * 9.81 * 0.2))
    from footfall.robots import load_robot
    cfg = load_robot("hyq")
    with pytest.raises(ValueError, match="motor"):
        Motor.from_config(cfg)
    m = Motor.from_config(load_robot("pegasus"))
    assert (m.kt, m.resistance, m.gear_ratio) == (0.217, 2.28, 25.0)


def test_stances_and_gait():
    f = st.EFFICIENT.footholds()
    assert f[0, 0] - f[2, 0] == pytest.approx(0.8) and f[0, 1] - f[1, 1] == pytest.approx(0.4)
    assert f[0, 0] - f[1, 0] == pytest.approx(0.1)  # left side ahead by the skew
    assert np.allclose(f.mean(axis=0), 0.0)
    assert st.EFFICIENT.skew == pytest.approx(0.5 * st.EFFICIENT.step_length)
    assert st.EFFICIENT.cog_height == 0.48
    assert st.SWING_ORDER_NAMES == ("RH", "RF", "LH", "LF")
    ph = st.six_creep_phases(15.0)
    assert len(ph) == 6 and sum(p.duration for p in ph) == pytest.approx(15.0)
    assert [p.leg for p in ph if p.kind == "swing"] == list(st.SWING_ORDER)
    plan = st.six_creep_plan("efficient", 2)
    feet, cog = plan[-1][1], plan[-1][2]
    assert np.allclose(feet, st.EFFICIENT.world_footholds(cog))  # back in the nominal stance
    assert cog[0] == pytest.approx(0.4)
    with pytest.raises(ValueError, match="unknown stance"):
        st.get_stance("sloppy")


def test_efficient_stance_holds_with_less_joule_heating(pegasus):
    from footfall.robots import load_robot
    cfg = st.apply_stance(load_robot("pegasus"), "baseline")
    assert cfg.body_height == pytest.approx(0.38) and cfg.gait.sequence == ["RH", "RF", "LH", "LF"]
    eff = st.static_joint_power(pegasus, "efficient")["joule"]
    base = st.static_joint_power(pegasus, "baseline")["joule"]
    assert eff < 0.8 * base
