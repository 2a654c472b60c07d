"""The wall clock's planner runs in its own process: requests go out, answers are polled."""
import time

from footfall.planner_process import PlannerProcess


def _double(x, y):
    if y < 0:
        raise ValueError("negative")
    return 2 * x + y


def _wait(p, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = p.poll()
        if got is not None:
            return got
        time.sleep(0.001)
    raise AssertionError("no answer")


def test_answers_come_back_tagged_and_errors_are_answers_too():
    p = PlannerProcess(_double)
    try:
        assert p.poll() is None  # nothing asked: nothing waits, and poll does not block
        p.submit("a", 3, 1)
        p.submit("b", 1, -1)
        assert _wait(p) == ("a", True, 7)
        tag, ok, err = _wait(p)
        assert (tag, ok) == ("b", False) and "negative" in err
        assert (p.requests, p.answers) == (2, 2)
    finally:
        p.close()


def test_an_answer_to_a_plan_that_changed_meanwhile_is_not_applied():
    from types import SimpleNamespace

    import numpy as np

    from footfall.control.adaptation import FootholdAdaptation

    class Planner:  # answers at once, from the plan it was given
        asynchronous = True

        def __init__(self):
            self.out = []

        def submit(self, tag, plan, k, leg, foot):
            self.out.append((tag, True, SimpleNamespace(states=["new"] * len(plan.states))))

        def poll(self):
            return self.out.pop(0) if self.out else None

    states = [SimpleNamespace(stance=np.zeros((4, 3)), swing_leg=None) for _ in range(6)]
    traj = SimpleNamespace(plan=SimpleNamespace(states=states), k=1, finish_segment=lambda: None,
                           ref=SimpleNamespace(done=True))
    a = FootholdAdaptation(traj, model=None, weight_n=100.0, replan=Planner())
    a._accept(0, np.array([0.1, 0.0, 0.0]), 0, "early")
    a._set_foothold(1, np.zeros(3), from_k=1)  # another edit before the answer is taken
    a.update(None, None, 4_000_000)
    assert a.events["replans_stale"] == 1 and a.events["replans"] == 0
    a._accept(0, np.array([0.1, 0.0, 0.0]), 0, "early")
    a.update(None, None, 8_000_000)
    assert a.events["replans"] == 1
    assert traj.plan.states[:2] != ["new", "new"] and traj.plan.states[2:] == ["new"] * 4
