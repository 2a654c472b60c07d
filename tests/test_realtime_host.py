"""The real-time host's pieces: CPU placement, the split EtherCAT cycle, the monitor's tick."""
import os

import numpy as np
import pytest

from footfall.hal import rt
from footfall.hal.ethercat.robot import EthercatRobot
from footfall.hal.interface import JointLimits
from footfall.hal.types import JointCommand
from footfall.robots import load_robot
from footfall.scheduler import Scheduler, SteppedClock, WallClock
from footfall.sim_backends.ethercat_emulator import EmulatedSegment, EmulatorServer, integrator_physics


def test_split_cpus_gives_the_loop_a_cpu_of_its_own_and_restore_undoes_pinning():
    cpus = rt.allowed_cpus()
    host, others = rt.split_cpus()
    if len(cpus) < 2:
        assert (host, others) == (None, set())
        pytest.skip("one CPU: nothing to split")
    assert host == max(cpus) and others == cpus - {host} and host not in others
    saved = rt.snapshot()
    try:
        assert rt.pin({host}) == [host]
        assert os.sched_getaffinity(0) == {host}
    finally:
        rt.restore(saved)
    assert os.sched_getaffinity(0) == cpus


def test_runner_refuses_a_cpu_it_may_not_use():
    from footfall.runner import RunOptions, UserError, _placement
    bad = max(rt.allowed_cpus() or {0}) + 64
    with pytest.raises(UserError, match=f"--cpu {bad}: this process may run on CPUs"):
        _placement(RunOptions(realtime=True, cpu=bad))


def _robot(split: bool):
    cfg = load_robot("hyq")
    seg = EmulatedSegment.for_robot(cfg, integrator_physics(cfg))
    srv = EmulatorServer(seg, "127.0.0.1", 0).start()
    big = np.full(12, 3.0)
    r = EthercatRobot(cfg, "127.0.0.1", srv.port, limits=JointLimits(-big, big, np.full(12, 150.0), np.full(12, 30.0)),
                      split_cycle=split)
    r.enable()
    return r, srv


def test_split_ethercat_cycle_sends_on_write_and_takes_the_answer_on_read():
    runs = {}
    for split in (False, True):
        r, srv = _robot(split)
        try:
            cmd = JointCommand(q_des=np.full(12, 0.2), kp=np.full(12, 40.0), kd=np.full(12, 2.0))
            qs = []
            for _ in range(60):
                r.write(cmd.copy())
                assert r.master.in_flight == split  # the frame is out, its answer not taken yet
                qs.append(r.read().joints.q.copy())
                assert not r.master.in_flight and not r.has_error, r.fault_reasons
            runs[split] = np.array(qs)
            assert r.master.lost_frames == 0
        finally:
            r.close()
            srv.stop()
    # lock-step segment: the same frames either way, the same trajectory
    np.testing.assert_array_equal(runs[False], runs[True])
    assert runs[True][-1].mean() > 0.05  # the drives moved toward the command


class _Hal:
    has_error = False

    def read(self):
        return None

    def write(self, cmd):
        pass

    def latch(self, *a):
        pass


class _Ctl:
    def update_reference(self, t):
        pass

    def tick(self, state, t):
        return JointCommand()


class _Est:
    def update(self, frame):
        return None


@pytest.mark.parametrize("clock, phase", [(SteppedClock(), 0), (WallClock(), 2)])
def test_monitor_runs_at_250_hz_beside_the_reference_update_in_lock_step_and_two_ticks_later_on_the_wall_clock(clock, phase):
    seen = {"traj": [], "monitor": []}
    sched = Scheduler(_Hal(), _Est(), _Ctl(), clock)
    sched.on_traj_tick = lambda t, f, s: seen["traj"].append(sched.counts["1000Hz"])  # the tick's index
    sched.on_monitor = lambda t, f, s: seen["monitor"].append(sched.counts["1000Hz"])
    sched.run(0.02)
    assert [k % 4 for k in seen["traj"]] == [0] * 5
    assert [k % 4 for k in seen["monitor"]] == [phase] * 5
