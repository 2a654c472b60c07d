"""Replay the host's reply rule over a CAN log: python tools/canlog_pending.py FILE.log

Reads a candump log that ``footfall run --can-log FILE.log`` wrote (commands Tx, the rest Rx) and
applies ``hal/can/bus.py``'s rule for each motor of each bus: a command frame adds a pending
request after the earlier ones are clamped to one (a request left unanswered stays pending for
one more cycle, no longer); a reply (id 0, the motor id in its first byte) takes one, and a reply
with none pending is a ``duplicate``. Prints, per bus and motor, the commands, the replies and
each duplicate's time from the log's first frame, and the latency from a command to the reply that
took it (median, p99, max). To set a walk's latched "two devices answer" beside what was logged.
Exit 0 when no duplicate is found, 1 when one is, 2 for a file it cannot read.
"""
import sys


def main(argv) -> int:
    if len(argv) != 1:
        print(__doc__.splitlines()[0], file=sys.stderr)
        return 2
    try:
        lines = open(argv[0]).read().splitlines()
    except OSError as e:
        print(f"canlog_pending: cannot read {argv[0]!r}: {e.strerror}", file=sys.stderr)
        return 2
    state: dict = {}  # (bus, motor) -> [pending, commands, replies, duplicates, open command times, latencies]
    t0 = None
    for n, ln in enumerate(lines, 1):
        p = ln.split()
        if not p:
            continue
        try:
            t, bus, (fid, data) = float(p[0].strip("()")), p[1], p[2].split("#")
            direction = p[3] if len(p) > 3 else "R"
            fid_i = int(fid, 16)
        except (ValueError, IndexError):
            print(f"canlog_pending: {argv[0]}:{n}: not a candump line: {ln[:80]!r}", file=sys.stderr)
            return 2
        t0 = t if t0 is None else t0
        if direction == "T" and 1 <= fid_i <= 0x7F:
            s = state.setdefault((bus, fid_i), [0, 0, 0, [], [], []])
            s[0] = min(s[0], 1) + 1
            s[1] += 1
            s[4] = s[4][-1:] + [t]
        elif direction == "R" and fid_i == 0 and len(data) >= 2:
            s = state.setdefault((bus, int(data[:2], 16)), [0, 0, 0, [], [], []])
            s[2] += 1
            if s[0] == 0:
                s[3].append(t - t0)
            else:
                s[0] -= 1
                if s[4]:
                    s[5].append(t - s[4].pop(0))
    found = False
    for (bus, motor), (_p, cmds, reps, dups, _o, lat) in sorted(state.items()):
        lat.sort()
        q = (f"latency median {lat[len(lat) // 2] * 1e6:.0f} us, p99 {lat[int(len(lat) * 0.99)] * 1e6:.0f}, "
             f"max {lat[-1] * 1e6:.0f}") if lat else "no reply taken"
        print(f"{bus} motor {motor}: {cmds} commands, {reps} replies, {len(dups)} duplicates"
              + (f" (first at {', '.join(f'{d:.4f}' for d in dups[:5])} s)" if dups else "") + f"; {q}")
        found = found or bool(dups)
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
