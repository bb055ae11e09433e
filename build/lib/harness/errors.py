"""The error type that the command line turns into one line and exit status 2."""
from ibr.errors import InputError


class UserError(InputError):
    """Bad input from the user or the environment: the message names the problem and how to fix it."""
