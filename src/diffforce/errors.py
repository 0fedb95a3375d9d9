"""The one error type for the user's mistakes.

`InputError` (a `ValueError`) is what diffforce raises for bad input: a parameter out of range, an
unknown name, a malformed config, a command-line mistake, an output folder it cannot use. Its
message names the parameter or key, its value and what is allowed. The command line reports it as
one line (exit status 2); any other exception is a bug in diffforce, reported as an internal error.
"""


class InputError(ValueError):
    """The user's input is wrong; the message says which parameter, its value and what is allowed."""


class ConfigError(InputError):
    """A malformed config: the message names the key."""


class UsageError(InputError):
    """A command-line mistake."""
