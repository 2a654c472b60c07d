"""The ``footfall`` command line.

Every user mistake (unknown robot, scenario or backend, a goal off the map, a missing bus, an
unreadable file) ends with one line on stderr and exit code 2; nothing is left half-written.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from pathlib import Path

from footfall.robots import ROBOTS

EXIT_USER = 2


def _quiet_native_output():
    """pybullet's C++ importer prints warnings on fd 1/2; keep the terminal for our own lines."""

    @contextlib.contextmanager
    def cm():
        if os.environ.get("FOOTFALL_VERBOSE"):
            yield
            return
        sys.stdout.flush()
        sys.stderr.flush()
        saved = os.dup(1)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            try:  # flush C stdio too, or its buffer reaches the terminal at exit
                import ctypes
                ctypes.CDLL(None).fflush(None)
            except OSError:
                pass
            os.dup2(saved, 1)
            os.close(saved)
            os.close(devnull)

    return cm()


def _write_report(report: dict, path: str | None) -> None:
    if not path:
        return
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(p.suffix + ".tmp")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(p)


def _summary(r: dict) -> str:
    c = r["control"]
    return (f"{r['robot']} on {r['scenario']} ({r['vmc']}): {'SUCCESS' if r['success'] else 'FAILED'} - {r['reason']}\n"
            f"  distance {r['distance_m']:.2f} m at {r['avg_speed_cm_s']:.2f} cm/s, {r['steps']} steps, "
            f"falls {r['falls']}, min base height {r['base_height_min_m']:.3f} m, "
            f"max roll/pitch {r['max_roll_pitch_rad']:.3f} rad\n"
            f"  sim {r['sim_time_s']:.1f} s in {r['wall_time_s']:.1f} s wall (RTF {r['real_time_factor']:.2f}); "
            f"tick p50 {c['tick_us_p50']:.0f} us, p99 {c['tick_us_p99']:.0f} us, max {c['tick_us_max']:.0f} us, "
            f"overruns {c['overruns']}")


# ------------------------------------------------------------------------------- commands
def cmd_run(args) -> int:
    from footfall.runner import RunOptions, run

    opt = RunOptions(robot=args.robot, backend=args.backend, scenario=args.scenario,
                     goal=tuple(args.goal) if args.goal else None, duration=args.duration,
                     seed=args.seed, vmc=args.vmc, state=args.state, noise=args.noise, gui=args.gui,
                     realtime=args.realtime, progress=not args.quiet,
                     channels=args.channels.split(",") if args.channels else None, can_log=args.can_log)
    with _quiet_native_output():
        report = run(opt)
    _write_report(report, args.report)
    print(_summary(report))
    if args.report:
        print(f"  report written to {args.report}")
    return 0 if report["success"] else 1


def cmd_bench(args) -> int:
    if args.target == "control":
        from footfall.bench import bench_control
        with _quiet_native_output():
            res = bench_control(robot=args.robot, seconds=args.seconds, vmc=None)
        if args.report:
            _write_report(res, args.report)
        return 0
    raise SystemExit(f"footfall bench: unknown target '{args.target}'")


def build_parser() -> argparse.ArgumentParser:
    from footfall.runner import BACKENDS, STATE_SOURCES, VMC_MODES, scenario_names

    ap = argparse.ArgumentParser(prog="footfall", description="Torque-controlled quadruped locomotion.")
    ap.add_argument("--version", action="version", version="footfall 0.1.0")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="walk a robot to a goal and write a report")
    r.add_argument("--robot", default="hyq", choices=ROBOTS)
    r.add_argument("--backend", default="pybullet", choices=BACKENDS)
    r.add_argument("--scenario", default="flat", choices=scenario_names())
    r.add_argument("--goal", nargs=2, type=float, metavar=("X", "Y"),
                   help="goal in world x, y [m] (default: the scenario's, or 1.5 m ahead)")
    r.add_argument("--duration", type=float, default=60.0, help="time limit, simulated seconds")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--vmc", default="lstsq", choices=VMC_MODES, help="foot-force distribution")
    r.add_argument("--state", default="ekf", choices=STATE_SOURCES,
                   help="where the controller's robot state comes from")
    r.add_argument("--no-noise", dest="noise", action="store_false", default=True,
                   help="ideal sensors (default: IMU noise and bias drift, encoder quantisation, load-cell noise)")
    r.add_argument("--gui", action="store_true", help="pybullet GUI (needs a display)")
    r.add_argument("--realtime", action="store_true", help="wall clock with deadlines instead of lock-step")
    r.add_argument("--channels", help="CAN channels, comma-separated (default: one bus per leg)")
    r.add_argument("--can-log", metavar="FILE", help="record raw CAN traffic (.log candump, .asc, .blf)")
    r.add_argument("--report", metavar="FILE.json")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="print timing figures")
    b.add_argument("target", choices=["control"])
    b.add_argument("--robot", default="hyq", choices=ROBOTS)
    b.add_argument("--seconds", type=float, default=10.0, help="simulated seconds of walking to time")
    b.add_argument("--report", metavar="FILE.json")
    b.set_defaults(func=cmd_bench)
    return ap


def main(argv=None) -> int:
    from footfall.hal.interface import HalError
    from footfall.runner import UserError

    with _quiet_native_output():  # pybullet announces its build time on import
        import pybullet  # noqa: F401
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, HalError, FileNotFoundError) as e:
        print(f"footfall {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print(f"footfall {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
