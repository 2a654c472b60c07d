"""The runtime's error for bad input, and the command line's exit codes (README, "Exit codes")."""

# 0 reached the goal (other commands: done), 1 not reached, 2 bad input, 3 a safety fault latched,
# 4 an internal error
EXIT_OK, EXIT_NOT_REACHED, EXIT_USER, EXIT_SAFETY, EXIT_INTERNAL = 0, 1, 2, 3, 4
# the log commands' (info, plot, replay, log recover): 1 a file that cannot be read at all, 3 a
# truncated or damaged one read up to its last intact chunk
EXIT_UNREADABLE, EXIT_TRUNCATED = 1, 3


class UserError(Exception):
    """A mistake in the command line or the inputs: one clear message, exit code 2."""
