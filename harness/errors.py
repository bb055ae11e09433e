"""The error type that the command line turns into one line and exit status 2."""


class UserError(ValueError):
    """Bad input from the user: the message names the problem and how to fix it."""
