"""The ``footfall`` command line.

Exit codes: 0 the robot reached the goal (other commands: done), 1 it did not, 2 bad input (one
line on stderr: an unknown robot, scenario or backend, a goal off the map, a missing bus, an
unusable terrain file, an absurd duration, an output path that would replace an input or cannot
be written), 3 a safety fault latched during the walk, 4 an internal error (a one-line summary,
then the traceback). Output paths are checked before the work starts, so a walk never runs when
its result could not be written, and nothing is left half-written.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import traceback

# The 1 kHz loop does many tiny linear-algebra calls: a threaded BLAS only adds latency (an EKF
# tick's p99 went from ~0.5 to ~4 ms with it). Set before numpy loads (footfall.robots imports
# it); a variable already set is kept.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from footfall.robots import ROBOTS  # noqa: E402

from footfall.errors import EXIT_INTERNAL, EXIT_OK, EXIT_USER  # noqa: E402
from footfall.report import run_exit_code, summary as _summary  # noqa: E402
from footfall.cli_args import live_address as _live_address  # noqa: E402
from footfall.cli_args import (MAX_DURATION_S, MAX_WATCHDOG_MS, Parser as _Parser, StartAction as _StartAction,  # noqa: E402,F401
                               duration as _duration, finite as _finite, milliseconds as _milliseconds,
                               positive as _positive, positive_seconds as _positive_seconds,
                               quiet_native_output as _quiet_native_output, seed as _seed)
PYBULLET_COMMANDS = ("run", "bench", "emulate", "trials")  # import pybullet (silence its banner)


def _write_report(report: dict, path: str | None) -> None:
    if path:
        from footfall.outputs import write_json
        write_json(path, report)


def _run_outputs(args):
    """``run``'s outputs, checked before anything is built (see footfall/outputs.py)."""
    from footfall.outputs import Output, check_outputs, terrain_inputs
    hint = ", pass --overwrite to replace it"
    check_outputs([Output("--log", args.log, replace=args.overwrite, hint=hint),
                   Output("--can-log", args.can_log, replace=args.overwrite, hint=hint),
                   Output("--report", args.report)], terrain_inputs(args.terrain))


# ------------------------------------------------------------------------------- commands
def cmd_run(args) -> int:
    from footfall.outputs import make_parent, replacing
    from footfall.runner import RunOptions, run

    _run_outputs(args)
    opt = RunOptions(robot=args.robot, backend=args.backend, scenario=args.scenario, terrain=args.terrain,
                     terrain_resolution=args.resolution, terrain_scale=args.scale,
                     goal=tuple(args.goal) if args.goal else None, start=args.start, duration=args.duration,
                     seed=args.seed, vmc=args.vmc, state=args.state, noise=args.noise, gui=args.gui,
                     realtime=args.realtime, cpu=args.cpu, progress=not args.quiet,
                     channels=args.channels.split(",") if args.channels else None, can_log=args.can_log,
                     can_log_clock=args.can_log_clock,
                     reply_timeout=args.reply_timeout, log=args.log, map=args.map, stance=args.stance,
                     foothold=args.foothold, faults=list(args.fault), watchdog_ms=args.watchdog_ms,
                     overwrite=args.overwrite, log_encoding=args.log_encoding, live=args.live)
    for path in (args.log, args.can_log):
        if path:
            make_parent(path)
    # --overwrite: the recorder itself only ever creates a new file; the old log is moved aside
    # and comes back when the run ends before recording (a bad goal, a missing bus)
    with replacing(args.log if args.overwrite else None), _quiet_native_output():
        report = run(opt)
    if args.log:  # the log's two clocks: its start wall time and the robot-clock span
        from footfall.loginfo import clock_summary
        report["log"] = clock_summary(args.log)
    _say(_summary(report))  # first: the result is on the terminal whatever happens to the file
    code = run_exit_code(report)
    if args.report:
        try:
            _write_report(report, args.report)
        except OSError as e:
            print(f"footfall run: error: cannot write the report to {args.report}: {e.strerror or e}",
                  file=sys.stderr)
            return EXIT_USER if code == EXIT_OK else code
        _say(f"  report written to {args.report}")
    return code


def _say(text: str) -> None:
    """Print to stdout; a reader that has gone (``footfall run ... | head``) loses the text, not the
    report: the walk's outputs are still written."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout at exit
        os.close(devnull)


def cmd_bench(args) -> int:
    from footfall.outputs import Output, check_outputs
    check_outputs([Output("--report", args.report), Output("--plot", args.plot)])
    t = args.target
    with _quiet_native_output() if t == "control" else contextlib.nullcontext():
        if t == "control":
            from footfall.bench.control import bench_control
            res = bench_control(robot=args.robot or "hyq", seconds=args.seconds)
        elif t == "can":
            from footfall.bench.can import run_bench
            res = run_bench(cycles=args.cycles, robot=args.robot or "pegasus")
        elif t == "ethercat":
            from footfall.bench.ethercat import run_bench
            res = run_bench(cycles=args.cycles, robot="hyq")
        elif t == "log":
            from footfall.bench.log import format_bench, run_bench
            res = run_bench(seconds=args.seconds, encoding=args.log_encoding, live=args.live, cpu=args.cpu)
            print(format_bench(res))
        elif t == "estimator":
            from footfall.bench.estimator import run_bench
            res = run_bench(robot=args.robot or "hyq")
        elif t == "plan":
            from footfall.bench.plan import run_bench
            res = run_bench(robot=args.robot or "hyq")
        elif t == "realtime":
            from footfall.bench.realtime import run_bench
            with _quiet_native_output():
                res = run_bench(robots=[args.robot] if args.robot else None, cpu=args.cpu, plot_path=args.plot)
        else:  # foothold
            from footfall.planning.bench_foothold import run_bench
            res = run_bench()
    if args.report:
        _write_report(res, args.report)
    return 0


def cmd_replay(args) -> int:
    from footfall.replay import replay
    return replay(args.log, check=args.check, start=args.start, end=args.end, rate=args.rate,
                  progress=not args.quiet, live=args.live)


def cmd_info(args) -> int:
    from footfall.loginfo import main as info_main
    return info_main([args.log])


def cmd_plot(args) -> int:
    from footfall.plots import main as plot_main
    return plot_main([args.log, "--out", args.out, "--knee", args.knee])


def cmd_emulate(args) -> int:
    if args.physics == "integrator":
        from footfall.sim_backends.emulator_process import integrator_physics as factory
    else:
        from footfall.backends import sim_physics_factory
        factory = sim_physics_factory(args.robot, args.scenario, args.seed)
    if args.transport == "ethercat-udp":
        from footfall.sim_backends.ethercat_emulator import emulate_main
        return emulate_main(args.robot, factory, host=args.host, port=args.port, clock=args.clock)
    from footfall.sim_backends.can_emulator import emulate_main
    channels = args.channels.split(",") if args.channels else None
    interface = {"can-udp": "udp_multicast", "socketcan": "socketcan", "can": None}[args.transport]
    emulate_main(args.robot, channels, interface, factory, clock=args.clock,
                 reply_latency_s=args.reply_latency_us * 1e-6)
    return 0


def cmd_plan(args) -> int:
    from footfall.outputs import Output, check_outputs, terrain_inputs
    check_outputs([Output("--out", args.out), Output("--plot", args.plot)], terrain_inputs(args.terrain))
    from footfall.planner_cli import plan_main
    with _quiet_native_output():
        return plan_main(args)


def cmd_trials(args) -> int:
    try:
        from footfall.trials_cli import main_args
    except ImportError as e:
        raise SystemExit(f"footfall trials: not available ({e})")
    with _quiet_native_output():
        return main_args(args)


def cmd_foothold(args) -> int:
    from footfall.planning import foothold_cli
    fn = {"dataset": foothold_cli.main_dataset, "train": foothold_cli.main_train,
          "eval": foothold_cli.main_eval, "benchmark": foothold_cli.main_benchmark}[args.action]
    return fn(args.rest)


def cmd_terrain(args) -> int:
    from pathlib import Path

    from footfall.outputs import Output, check_outputs, make_parent
    from footfall.sim_backends import terrain_gen
    out = Path(args.out)
    if out.suffix.lower() != ".npy":
        raise ValueError(f"--out {out}: the height map is written as .npy (its sidecar .json beside it)")
    hint = ", pass --overwrite to replace it"
    check_outputs([Output("--out", out, args.overwrite, hint),
                   Output("--out's sidecar", out.with_suffix(".json"), args.overwrite, hint)])
    t = terrain_gen.generate(args.kind, args.difficulty, args.seed)
    make_parent(out)
    terrain_gen.save(t, out, overwrite=True)
    nx, ny = t.heights.shape
    print(f"{t.kind} at difficulty {t.difficulty:g} (seed {t.seed}): {nx} x {ny} cells of {100 * t.resolution:g} cm, "
          f"x {t.origin[0]:g}..{t.origin[0] + (nx - 1) * t.resolution:.2f} m, start {t.start[0]:g} m, goal "
          f"{t.goal[0]:.2f} m; wrote {out} and {out.with_suffix('.json')}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from footfall.campaign import difficulty_arg
    from footfall.courses import scenario_names
    from footfall.options import (BACKENDS, BENCH_TARGETS, CAN_LOG_CLOCKS, DEVICE_CLOCKS, EMULATOR_PHYSICS,
                                  FOOTHOLDS, LOG_ENCODINGS, MAPS, STANCES, STATE_SOURCES, TRANSPORTS, VMC_MODES)

    ap = _Parser(prog="footfall", description="Torque-controlled quadruped locomotion.",
                 epilog="exit codes: 0 goal reached (or done), 1 goal not reached, 2 bad input, "
                        "3 a safety fault latched, 4 internal error")
    ap.add_argument("--version", action="version", version="footfall 0.1.0")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="walk a robot to a goal and write a report")
    r.add_argument("--robot", default="hyq", choices=ROBOTS)
    r.add_argument("--backend", default="pybullet", choices=BACKENDS)
    r.add_argument("--scenario", default="flat", choices=scenario_names())
    r.add_argument("--terrain", metavar="FILE",
                   help="your own ground: a height map .npy/.npz/.png instead of a scenario (start and goal "
                        "0.6 m inside its low-x and high-x edges)")
    r.add_argument("--resolution", type=float, help="terrain file: cell size [m] (else from the .npz or a sidecar .json)")
    r.add_argument("--scale", type=float, help="terrain PNG: metres for white (else from a sidecar .json)")
    r.add_argument("--start", nargs="+", type=_finite, action=_StartAction, metavar="X_Y_YAW",
                   help="X Y [YAW]: start pose in world x, y [m] and yaw [rad] (default: the scenario's or the terrain "
                        "sidecar's, else 0.6 m inside the terrain's low-x edge)")
    r.add_argument("--goal", nargs=2, type=_finite, metavar=("X", "Y"),
                   help="goal in world x, y [m] (default: the scenario's, or 1.5 m ahead)")
    r.add_argument("--duration", type=_duration, default=None, metavar="S",
                   help="time limit, simulated seconds, at most 86400 (default: 60, or 1.5 x the plan's "
                        "duration + 10 when longer)")
    r.add_argument("--seed", type=_seed, default=0)
    r.add_argument("--vmc", default="lstsq", choices=VMC_MODES, help="foot-force distribution")
    r.add_argument("--state", default="ekf", choices=STATE_SOURCES,
                   help="where the controller's robot state comes from")
    r.add_argument("--no-noise", dest="noise", action="store_false", default=True,
                   help="ideal sensors (default: IMU noise and bias drift, encoder quantisation, load-cell noise)")
    r.add_argument("--gui", action="store_true", help="pybullet GUI (needs a display)")
    r.add_argument("--realtime", action="store_true",
                   help="wall clock with deadlines instead of lock-step; SCHED_FIFO and mlockall where "
                        "permitted (the report's realtime section says what was granted)")
    r.add_argument("--cpu", type=int, default=None, metavar="N", help="--realtime: pin the control loop to CPU N")
    r.add_argument("--channels", help="CAN channels, comma-separated (default: one bus per leg)")
    r.add_argument("--can-log", metavar="FILE", help="record raw CAN traffic (.log candump, .asc, .blf; "
                   "commands Tx, the rest Rx, one time order over all buses)")
    r.add_argument("--can-log-clock", choices=CAN_LOG_CLOCKS, default=None,
                   help="time stamps of --can-log: the robot's clock (default in lock-step) or Unix wall "
                        "time (default with --realtime)")
    r.add_argument("--reply-timeout", type=_positive_seconds, metavar="S",
                   help="can-udp / socketcan: deadline for the motors' replies, and the emulator's for a "
                        "whole command set (default 0.05 s); raise it where the emulation runs below 1 kHz")
    r.add_argument("--stance", choices=STANCES,
                   help="Pegasus paper's nominal stance (default: the robot config's)")
    r.add_argument("--foothold", choices=FOOTHOLDS, default=None,
                   help="footholds from the planner's search (default), or refined by the CNN / its labeller")
    r.add_argument("--map", default="offline", choices=MAPS,
                   help="planner's map: the offline one, or one lidar rotation at the start")
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a fault: KIND[:joint=J][:at=S][:for=S][:pct=P][:ms=M], KIND one of nan-command, "
                        "nan-joint, gyro-spike, motor-silent, frame-loss, over-temperature, forged-reply, "
                        "second-commander, stall (repeatable)")
    r.add_argument("--watchdog-ms", type=_milliseconds, default=None, metavar="MS",
                   help="a control tick this late latches damping (default 5 ms with --realtime, 1000 ms in "
                        "lock-step simulation)")
    r.add_argument("--log", metavar="RUN.mcap", help="record the run to MCAP (opens in Foxglove; footfall replay); "
                                                     "a new file unless --overwrite")
    r.add_argument("--log-encoding", choices=LOG_ENCODINGS, default="protobuf",
                   help="--log's message encoding: protobuf (compact, the default) or json (readable by hand)")
    r.add_argument("--live", metavar="[HOST:]PORT", type=_live_address,
                   help="serve the log's channels live over the Foxglove WebSocket protocol (host 127.0.0.1 "
                        "unless given); open ws://HOST:PORT in Foxglove")
    r.add_argument("--report", metavar="FILE.json", help="the run report (JSON; an existing report is replaced)")
    r.add_argument("--overwrite", action="store_true",
                   help="--log and --can-log may replace an existing file (never an input or each other)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="print timing figures (median and p99)")
    b.add_argument("target", choices=BENCH_TARGETS,
                   help="realtime: --realtime walks against emulators in their own process (overruns, latency)")
    b.add_argument("--robot", default=None, choices=ROBOTS)
    b.add_argument("--seconds", type=float, default=10.0, help="seconds to time (control: simulated walking)")
    b.add_argument("--cycles", type=int, default=2000, help="bus cycles to time (can, ethercat)")
    b.add_argument("--report", metavar="FILE.json")
    b.add_argument("--plot", metavar="FILE.png", help="realtime: tick-latency histogram and overruns over time")
    b.add_argument("--cpu", type=int, default=None, metavar="N",
                   help="realtime, log: pin the control loop to CPU N (log: at SCHED_FIFO, the writer on the other CPUs)")
    b.add_argument("--log-encoding", choices=LOG_ENCODINGS, default="protobuf", help="log: the log's encoding")
    b.add_argument("--live", action="store_true",
                   help="log: also time the tick with a live client subscribed to every channel")
    b.set_defaults(func=cmd_bench)

    rp = sub.add_parser("replay", help="feed a log through estimation and control again")
    rp.add_argument("log")
    rp.add_argument("--check", action="store_true", help="compare with the recorded outputs; exit 1 on a deviation")
    rp.add_argument("--start", type=float, help="seconds after the first frame")
    rp.add_argument("--end", type=float, help="seconds after the first frame")
    rp.add_argument("--rate", type=float, default=0.0, help="1 = recorded speed, 0 = as fast as possible")
    rp.add_argument("--live", metavar="[HOST:]PORT", type=_live_address,
                    help="serve the replayed walk over the Foxglove WebSocket protocol (host 127.0.0.1 unless "
                         "given; with --rate 1 at recorded speed)")
    rp.add_argument("--quiet", action="store_true")
    rp.set_defaults(func=cmd_replay)

    i = sub.add_parser("info", help="channels, counts, rates and duration of a log")
    i.add_argument("log")
    i.set_defaults(func=cmd_info)

    pl = sub.add_parser("plot", help="PNG plots of a log (torques, height, path, ticks, COT)")
    pl.add_argument("log")
    pl.add_argument("--out", default="plots")
    pl.add_argument("--knee", default="LF", choices=["LF", "RF", "LH", "RH"])
    pl.set_defaults(func=cmd_plot)

    from footfall.log_cli import add_parser as add_log_parser
    add_log_parser(sub)  # footfall log recover

    e = sub.add_parser("emulate", help="run a robot's emulated devices (driven by pybullet) on a bus",
                       description="Run a robot's emulated devices (MIT-mode motors and sensor nodes on CAN, "
                                   "or a CiA 402 EtherCAT segment on UDP) until SIGINT or SIGTERM.")
    e.add_argument("--robot", default="pegasus", choices=ROBOTS)
    e.add_argument("--transport", default="can", choices=TRANSPORTS,
                   help="can: python-can's configured interface (or udp_multicast)")
    e.add_argument("--channels", help="comma-separated CAN channels (default: one per leg)")
    e.add_argument("--host", default="127.0.0.1")
    e.add_argument("--port", type=int, default=34980,
                   help="EtherCAT UDP port (default 34980 = 0x88A4, which Wireshark dissects as EtherCAT; "
                        "0: any free port; one in use is an error)")
    e.add_argument("--scenario", default="flat", choices=scenario_names())
    e.add_argument("--seed", type=_seed, default=0)
    e.add_argument("--clock", default="wall", choices=DEVICE_CLOCKS,
                   help="wall (default): the devices run on their own clock, as hardware does: physics at "
                        "1 kHz of wall time whether or not commands come (absolute deadlines; the "
                        "emulator's own overruns are counted), each motor answers every command frame "
                        "after --reply-latency-us, EtherCAT drives take the newest process image each "
                        "cycle, command watchdogs count wall time; joints are held where they start until "
                        "their motor is first driven. stepped: lock-step, the host's command sets (CAN) or "
                        "cyclic frames (EtherCAT) step the physics, nothing moves without them "
                        "(deterministic: tests, replay)")
    e.add_argument("--reply-latency-us", type=_positive("microseconds", 100000.0), default=150.0, metavar="US",
                   help="CAN, wall clock: how long after a command frame its motor's reply goes (default "
                        "150; real drives answer in ~100-300)")
    e.add_argument("--physics", default="pybullet", choices=EMULATOR_PHYSICS,
                   help="what drives the devices: the pybullet world (--scenario, --seed), or twelve "
                        "free rotors (bring-up, protocol tests)")
    e.set_defaults(func=cmd_emulate)

    p = sub.add_parser("plan", help="plan a path over a terrain (cost map, body path, footholds)")
    p.add_argument("--robot", default="hyq", choices=ROBOTS)
    p.add_argument("--scenario", default="pallet", choices=scenario_names())
    p.add_argument("--terrain", metavar="FILE", help="height map .npy/.npz/.png instead of a scenario")
    p.add_argument("--resolution", type=float, help="terrain file: cell size [m]")
    p.add_argument("--scale", type=float, help="terrain PNG: metres for white (else from a sidecar .json)")
    p.add_argument("--start", nargs="+", type=_finite, action=_StartAction, metavar="X_Y_YAW",
                   help="X Y [YAW]: start pose, world x, y [m] and yaw [rad] (as footfall run)")
    p.add_argument("--goal", nargs=2, type=_finite, metavar=("X", "Y"))
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--algorithm", default="dijkstra", choices=["dijkstra", "astar"])
    p.add_argument("--foothold", default="planner", choices=["planner", "cnn", "heuristic"],
                   help="footholds from the planner's search, the CNN or its labeller")
    p.add_argument("--stance", choices=["efficient", "baseline"], help="Pegasus paper's nominal stance")
    p.add_argument("--out", metavar="PLAN.json")
    p.add_argument("--plot", metavar="PLAN.png")
    p.set_defaults(func=cmd_plan)

    t = sub.add_parser("trials", help="seeded trials in parallel: a Table I-style result, or a terrain campaign",
                       description="Seeded runs of one course (--scenario), of height maps (--terrain FILE, "
                                   "--terrains DIR) or of generated courses (--generate KIND --levels K): success "
                                   "and speed as a table, a JSON report (--report) and, for terrain campaigns, a "
                                   "plot of success against difficulty (--plot). Exit 0 when the trials ran "
                                   "(whatever their outcomes), 2 on bad input, 4 on an internal error.")
    t.add_argument("--robot", default="hyq", choices=ROBOTS)
    t.add_argument("--scenario", default=None, choices=scenario_names(), help="a built-in course (default pallet)")
    t.add_argument("--trials", type=int, default=10,
                   help="runs per course (seeds SEED ... SEED+N-1); --generate: courses per kind and level")
    t.add_argument("--seed", type=_seed, default=0, help="first seed; trial i uses seed + i")
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--vmc", default="lstsq", choices=VMC_MODES)
    t.add_argument("--state", default="ekf", choices=STATE_SOURCES)
    t.add_argument("--duration", type=_duration, default=None, metavar="S",
                   help="time limit per run, simulated seconds, at most 86400 (default: as footfall run)")
    t.add_argument("--start", nargs="+", type=_finite, action=_StartAction, metavar="X_Y_YAW",
                   help="X Y [YAW]: start pose of every run (as footfall run)")
    t.add_argument("--goal", nargs=2, type=_finite, metavar=("X", "Y"), help="goal of every run (as footfall run)")
    t.add_argument("--watchdog-ms", type=_milliseconds, default=None, metavar="MS",
                   help="as footfall run's (a lock-step tick this late in wall time latches damping: raise it on "
                        "a machine whose processes may be paused)")
    t.add_argument("--report", metavar="REPORT.json", help="the JSON report (an existing one only with --overwrite)")
    from footfall.trials_cli import add_common_arguments
    add_common_arguments(t)
    t.set_defaults(func=cmd_trials)

    tr = sub.add_parser("terrain", help="generated height maps for --terrain (footfall terrain generate -h)")
    tg = tr.add_subparsers(dest="action", required=True, metavar="ACTION").add_parser(
        "generate", help="a course of one kind at a difficulty (0-1), as .npy + sidecar .json")
    tg.add_argument("--kind", required=True, choices=["rough", "stairs", "gaps", "stones", "ramps", "mixed"],
                    help="what difficulty scales is listed per kind in the README")
    tg.add_argument("--difficulty", type=difficulty_arg, default=0.5, metavar="D", help="0 (easiest) to 1 (default 0.5)")
    tg.add_argument("--seed", type=_seed, default=0)
    tg.add_argument("--out", required=True, metavar="FILE.npy")
    tg.add_argument("--overwrite", action="store_true", help="replace an existing FILE.npy / FILE.json")
    tg.set_defaults(func=cmd_terrain)

    f = sub.add_parser("foothold", help="the CNN foothold classifier: dataset, train, eval, benchmark")
    f.add_argument("action", choices=["dataset", "train", "eval", "benchmark"])
    f.add_argument("rest", nargs=argparse.REMAINDER, help="options of the action (see footfall foothold ACTION -h)")
    f.set_defaults(func=cmd_foothold)
    return ap


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def main(argv=None) -> int:
    """The ``footfall`` command; returns the exit code (see the module doc)."""
    command = "command"
    try:
        from footfall.hal.interface import HalError
        from footfall.outputs import OutputError
        from footfall.runner import UserError

        ap = build_parser()
        try:
            args = ap.parse_args(argv)
        except SystemExit as e:  # -h, --version, or a mistake argparse already printed
            return e.code if isinstance(e.code, int) else EXIT_USER
        command = args.command
        if command in PYBULLET_COMMANDS:
            with _quiet_native_output():  # pybullet announces its build time on import
                import pybullet  # noqa: F401
        return args.func(args)
    except (UserError, HalError, OutputError, FileNotFoundError, ValueError) as e:
        print(f"footfall {command}: error: {_one_line(e)}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print(f"footfall {command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head & co.
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except Exception as e:  # noqa: BLE001 - a bug: say so in one line, then show where
        print(f"footfall {command}: internal error: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        traceback.print_exc()
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
