"""``footfall log ...``: tools on log files (``footfall log recover IN OUT``).

Exit codes of the log commands (``info``, ``plot``, ``replay`` and ``log recover`` alike):
0 a complete file, 3 a truncated or damaged one read up to its last intact chunk (the message
says how much was recovered), 1 a file that cannot be read at all (not MCAP, nothing intact),
2 bad input (a usage mistake, an output that exists without ``--overwrite``).
"""
from __future__ import annotations

import sys

from footfall.errors import EXIT_OK, EXIT_TRUNCATED, EXIT_UNREADABLE, EXIT_USER


def cmd_recover(args) -> int:
    import os

    from footfall.hal.log.reader import LogError
    from footfall.hal.log.recover import recover
    if os.path.exists(args.out) and not args.overwrite:
        print(f"footfall log recover: error: {args.out} exists (pass --overwrite to replace it)", file=sys.stderr)
        return EXIT_USER
    try:
        r = recover(args.log, args.out, overwrite=args.overwrite)
    except LogError as e:
        print(f"footfall log recover: {e}", file=sys.stderr)
        return EXIT_UNREADABLE
    st = r.status
    print(f"wrote {args.out}: {r.messages:,} messages on {r.channels} channels in {r.chunks} chunks"
          + (f", {r.attachments} attachment(s)" if r.attachments else ""))
    if st.complete and not st.bad_chunks:
        print(f"{args.log} was complete: nothing lost")
        return EXIT_OK
    what = st.note or f"{st.bad_chunks} corrupt chunk(s) skipped"
    print(f"warning: {args.log}: {what}", file=sys.stderr)
    return EXIT_TRUNCATED


def add_parser(sub) -> None:
    """Add ``log`` (with its actions) to the ``footfall`` command's subparsers."""
    lg = sub.add_parser("log", help="log files: recover a truncated one (footfall log recover -h)")
    actions = lg.add_subparsers(dest="action", required=True, metavar="ACTION")
    rc = actions.add_parser("recover", help="write a complete, indexed MCAP from the intact chunks of a log",
                            description="Read LOG up to its last intact chunk (a run killed, a disk full) and "
                                        "write OUT: every intact message, schema, channel, metadata record and "
                                        "attachment, with the summary and indexes the stock MCAP readers need. "
                                        "Exit 0: LOG was complete; 3: it was truncated or damaged and OUT holds "
                                        "what was intact; 1: nothing could be read; 2: OUT exists.")
    rc.add_argument("log", metavar="LOG.mcap")
    rc.add_argument("out", metavar="OUT.mcap")
    rc.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    rc.set_defaults(func=cmd_recover)
