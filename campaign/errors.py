"""User-facing errors: one line, exit code 2, no traceback (see cli.main)."""


class UserError(Exception):
    """Bad input or usage; the message names the field or file and what was expected."""
