"""The runtime's error for bad input."""


class UserError(Exception):
    """A mistake in the command line or the inputs: one clear message, exit code 2."""
