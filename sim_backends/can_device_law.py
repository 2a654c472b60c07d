"""The emulated MIT-mode drives' arithmetic for all motors at once, compiled: the newest command
frames decoded into the command registers, the on-device law with its watchdog, the torque and
current limits and the winding's heating. One call each per device cycle instead of some sixty
numpy calls on 12-element arrays (most of a device cycle's own Python time); :func:`device_cycle`
runs them all (and the motor positions, the hold, the physics' command) in one call.

Bit for bit what the numpy form gave (tests/test_can_bus.py holds the decode to
``mit.Ranges.to_float`` and the law to its numpy reference): float32 in the firmware's order for
the decode, float64 and numpy's order of operations for the law; ``np.clip``'s semantics."""
from __future__ import annotations

import numpy as np
from numba import njit

from footfall.hal.can.mit_kernel import pack_replies


@njit(cache=True)
def decode_commands(rows, got, lo, full, span, cmd) -> None:
    """rows: (n, 8) uint8 command payloads; cmd: (5, n) float64 registers (p, v, kp, kd, t),
    written where ``got``. lo, span: (5, n) float32; full: (5, 1) float32."""
    n = rows.shape[0]
    for j in range(n):
        if not got[j]:
            continue
        r0, r1, r2, r3 = np.int32(rows[j, 0]), np.int32(rows[j, 1]), np.int32(rows[j, 2]), np.int32(rows[j, 3])
        r4, r5, r6, r7 = np.int32(rows[j, 4]), np.int32(rows[j, 5]), np.int32(rows[j, 6]), np.int32(rows[j, 7])
        ints = ((r0 << 8) | r1, (r2 << 4) | (r3 >> 4), ((r3 & 0xF) << 8) | r4,
                (r5 << 4) | (r6 >> 4), ((r6 & 0xF) << 8) | r7)
        for f in range(5):
            x = np.float32(ints[f])
            x = x * span[f, j]
            x = x / full[f, 0]
            x = x + lo[f, j]
            cmd[f, j] = np.float64(x)


@njit(cache=True)
def law(cmd, p, v, t_ref, last_cmd, timeout_s, armed, tripped, timed_out, timeout_kd, enabled, error,
        tau) -> int:
    """The PD law on each motor's newest command into ``tau``; a motor armed and silent for more
    than ``timeout_s`` (``t_ref - last_cmd``) trips its watchdog (brakes: -timeout_kd v); a
    disabled or faulted motor gives 0. Returns the motors that tripped now."""
    n = p.shape[0]
    trips = 0
    for j in range(n):
        x = cmd[2, j] * (cmd[0, j] - p[j]) + cmd[3, j] * (cmd[1, j] - v[j]) + cmd[4, j]
        if armed[j] and not tripped[j] and (t_ref - last_cmd[j]) > timeout_s:
            tripped[j] = True
            trips += 1
        timed_out[j] = tripped[j]
        if timed_out[j]:
            x = -timeout_kd * v[j]
        if not enabled[j] or error[j] != 0:
            x = 0.0
        tau[j] = x
    return trips


@njit(cache=True)
def limits_and_heat(tau, t_max, kt_out, i_max, resistance, temperature, ambient, r_th, c_th, dt,
                    temp_limit, error, current, tau_motor) -> None:
    """Clip the torque to ``t_max`` and its current to ``i_max`` (the torque follows the current),
    heat the winding by one cycle; over ``temp_limit`` a motor without an error gets error 1."""
    n = tau.shape[0]
    for j in range(n):
        x = tau[j]
        if x < -t_max[j]:
            x = -t_max[j]
        if x > t_max[j]:
            x = t_max[j]
        c = x / kt_out[j]
        if c < -i_max[j]:
            c = -i_max[j]
        if c > i_max[j]:
            c = i_max[j]
        current[j] = c
        tau_motor[j] = c * kt_out[j]
        heat = c * c * resistance[j] - (temperature[j] - ambient) / r_th
        temperature[j] += dt * heat / c_th
        if temperature[j] > temp_limit and error[j] == 0:
            error[j] = 1


@njit(cache=True, inline="always")
def motor_positions(q, dq, direction, offset, zero, p, v) -> None:
    """The motors' positions and velocities ``p, v`` as the drives measure them, from the joints'
    ``q, dq`` (each motor's direction, its mounting offset and the zero set on it)."""
    for j in range(q.shape[0]):
        p[j] = direction[j] * (q[j] - offset[j]) - zero[j]
        v[j] = direction[j] * dq[j]


# device_cycle's arrays: each array argument of a compiled call costs ~650 instructions (a
# small-array kernel's whole work), so the per-motor registers travel as rows of three arrays
FLAG_ROWS = ("got", "_got_step", "armed", "enabled", "tripped", "timed_out")  # bool
STATE_ROWS = ("last_cmd_t", "last_cmd_wall", "zero", "temperature", "current", "tau_motor", "_tau", "_p", "_v")
CONST_ROWS = ("direction", "offset", "t_max", "kt_out", "i_max", "resistance")


@njit(cache=True)
def device_cycle(rows, flags, lo, full, span, cmd, st, const, error, q, dq, hold, held, jc, t_dev, t_ref,
                 wall_watchdog, timeout_s, timeout_kd, ambient, r_th, c_th, dt, temp_limit, out) -> None:
    """One device cycle's arithmetic, in the order the emulator's numpy form had it: the commands
    that came (flags ``got``, moved to ``_got_step`` and cleared) decoded into ``cmd``, their motors'
    command time set (``last_cmd_t = t_dev``) and armed where enabled; the motor positions ``_p,
    _v`` from the joints ``q, dq``; the law (watchdog: ``t_ref`` against ``last_cmd_wall`` where
    ``wall_watchdog``, else ``last_cmd_t``); the held joints (``held``, cleared once their motor is
    armed and enabled: PD ``hold[0], hold[1]`` to ``hold[2]``; ``held`` of length 0: none); limits
    and heat; the physics' command ``jc`` (JointCommand rows q_des, dq_des, kp, kd, tau_ff: kp = kd
    = 0, tau_ff = direction tau_motor). Rows: FLAG_ROWS, STATE_ROWS, CONST_ROWS. ``out``:
    [commands taken, watchdog trips, joints still held]."""
    got_in, got, armed, enabled, tripped, timed_out = flags[0], flags[1], flags[2], flags[3], flags[4], flags[5]
    last_cmd_t, last_wall, zero, temperature = st[0], st[1], st[2], st[3]
    current, tau_motor, tau, p, v = st[4], st[5], st[6], st[7], st[8]
    direction, offset, t_max, kt_out, i_max, resistance = const[0], const[1], const[2], const[3], const[4], const[5]
    n = q.shape[0]
    n_got = 0
    for j in range(n):
        g = got_in[j]
        got[j] = g
        got_in[j] = False
        if g:
            n_got += 1
    if n_got:
        decode_commands(rows, got, lo, full, span, cmd)
        for j in range(n):
            if got[j]:
                last_cmd_t[j] = t_dev
                armed[j] = armed[j] | enabled[j]
    motor_positions(q, dq, direction, offset, zero, p, v)
    last_ref = last_wall if wall_watchdog else last_cmd_t
    out[1] = law(cmd, p, v, t_ref, last_ref, timeout_s, armed, tripped, timed_out, timeout_kd, enabled, error, tau)
    n_held = 0
    if held.shape[0]:
        for j in range(n):
            if held[j] and armed[j] and enabled[j]:
                held[j] = False
            if held[j]:
                n_held += 1
        if n_held:
            for j in range(n):
                if held[j]:
                    tau[j] = hold[0, j] * (hold[2, j] - p[j]) - hold[1, j] * v[j]
    out[0] = n_got
    out[2] = n_held
    limits_and_heat(tau, t_max, kt_out, i_max, resistance, temperature, ambient, r_th, c_th, dt, temp_limit, error,
                    current, tau_motor)
    for j in range(n):
        jc[2, j] = 0.0
        jc[3, j] = 0.0
        jc[4, j] = direction[j] * tau_motor[j]


@njit(cache=True)
def reply_rows(q, dq, st, const, flags, error, err_watchdog, ids, lo, hi, full, span, temp_offset, rows) -> int:
    """Every motor's reply payload for the joints' state ``q, dq`` into ``rows`` (n, 8): the motor
    positions as the law sees them, the winding's torque and temperature, the error byte (a tripped
    watchdog as ``err_watchdog`` where no other error). ``mit_kernel.pack_replies``' result: -1,
    or where a non-finite value is (nothing packed then)."""
    n = q.shape[0]
    direction, offset, zero = const[0], const[1], st[2]
    p, v, err = np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    motor_positions(q, dq, direction, offset, zero, p, v)
    tripped = flags[4]
    for j in range(n):
        e = error[j]
        err[j] = err_watchdog if tripped[j] and e == 0 else e
    return pack_replies(ids, p, v, st[5], st[3], err, lo, hi, full, span, temp_offset, rows)


def warm_up(ranges) -> None:
    """Compile (or load from the cache) the three kernels on scratch arrays of the real types."""
    n = ranges.n
    z, b, e = np.zeros(n), np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.int64)
    decode_commands(np.zeros((n, 8), dtype=np.uint8), b, ranges._lo5, ranges._full5, ranges._span5,
                    np.zeros((5, n)))
    law(np.zeros((5, n)), z, z, 0.0, z.copy(), 0.05, b.copy(), b.copy(), b.copy(), 1.0, b.copy(), e, z.copy())
    limits_and_heat(z.copy(), z + 1.0, z + 1.0, z + 1.0, z, z + 25.0, 25.0, 1.5, 150.0, 1e-3, 100.0, e.copy(),
                    z.copy(), z.copy())
    const = np.ones((len(CONST_ROWS), n))
    reply_rows(z, z, np.zeros((len(STATE_ROWS), n)), const, np.zeros((len(FLAG_ROWS), n), dtype=np.bool_), e, 8,
               np.zeros(n, dtype=np.int64), ranges._rlo, ranges._rhi, ranges._rfull, ranges._rspan, 0.0,
               np.zeros((n, 8), dtype=np.uint8))
    for held in (np.zeros(n, dtype=np.bool_), np.zeros(0, dtype=np.bool_)):
        device_cycle(np.zeros((n, 8), dtype=np.uint8), np.zeros((len(FLAG_ROWS), n), dtype=np.bool_), ranges._lo5,
                     ranges._full5, ranges._span5, np.zeros((5, n)), np.zeros((len(STATE_ROWS), n)), const, e.copy(),
                     z.copy(), z.copy(), np.zeros((3, n)), held, np.zeros((5, n)), 0.0, 0.0, True, 0.05, 1.0, 25.0,
                     1.5, 150.0, 1e-3, 100.0, np.zeros(3, dtype=np.int64))
