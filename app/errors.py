"""The one exception type for mistakes a user can fix (bad file, bad option, bad value).

The command line prints a `UserError` as a single line and exits non-zero; any other exception is a
bug and shows its traceback only with `--debug`.
"""


class UserError(Exception):
    """A problem in the user's input, with a message that names the place and what was expected."""
