"""The one exception type for bad input to `ibr` (a file, an array, an option), as opposed to a bug."""


class InputError(ValueError):
    """Bad input: the message names the problem and how to fix it.

    Callers that turn bad input into a one-line message (the ``ibr-harness`` command line) catch
    this type only, so any other exception, a plain ``ValueError`` from a bug included, keeps its
    traceback.
    """
