"""``footfall bench estimator``: the EKF's cost per 1 kHz tick on a synthetic crawl."""
from __future__ import annotations

from footfall.bench import summary


def run_bench(robot: str = "hyq", duration: float = 3.0, verbose: bool = True) -> dict:
    """EKF cost per 1 kHz tick (IMU prediction + kinematic update of the stance feet, output
    state included) on a synthetic crawl through the simulator's sensor models; prints and
    returns median / p99 in microseconds."""
    from footfall.estimation.synthetic import run_filter, synthetic_walk
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    from footfall.sim_backends.sensors import SensorNoise, SensorSuite

    model = RobotModel(load_robot(robot))
    truth = synthetic_walk(model, duration=duration)
    run = run_filter(model, truth, SensorSuite(SensorNoise.for_robot(robot), 0), nees_every=0)
    us = run.tick_us[200:] if len(run.tick_us) > 400 else run.tick_us
    res = {"robot": robot, "compiled": run.ekf.compiled, "ticks": int(len(us)), **summary(us, "us"),
           "target_median_us": 100.0}
    res["meets_target"] = res["median_us"] <= res["target_median_us"]
    if verbose:
        print(f"EKF ({robot}, 27-state, 1 kHz, compiled): median {res['median_us']:.1f} us, "
              f"p99 {res['p99_us']:.1f} us, mean {res['mean_us']:.1f} us over {res['ticks']} ticks "
              f"(target <= {res['target_median_us']:.0f} us median)")
    return res
