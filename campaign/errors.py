"""User-facing errors: one line, exit code 2, no traceback (see cli.main)."""


class UserError(Exception):
    """Bad input or usage; the message names the field or file and what was expected."""


class RunFailed(RuntimeError):
    """A run that cannot finish: numerical failure, or an unreadable run file."""


class FailedInBatch(RunFailed):
    """A run that its GPU batch reported failed (the batch itself went on)."""
