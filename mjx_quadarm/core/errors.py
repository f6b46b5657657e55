"""The package's errors and the command line's exit statuses.

- ``SpecError``: bad input (a spec, a flag, a file); one line naming the field, exit 2.
- ``RunFailure``: the input was fine but the run could not go on (the distributed runtime did not
  start or was lost, another process of a sweep failed, chunks missing after every process
  finished); one line, exit ``EXIT_RUN`` (3).
- ``BudgetSpent``: ``--max-seconds`` ran out; the work so far is kept, exit ``EXIT_BUDGET`` (75,
  ``EX_TEMPFAIL``: rerun the same command to go on).

0 is success, 1 an unexpected error (a bug: Python's traceback), 130 a Ctrl-C.
"""

EXIT_SPEC = 2
EXIT_RUN = 3
EXIT_BUDGET = 75


class SpecError(ValueError):
    """A spec, flag or file that cannot be used; the message starts with the field's name."""


class RunFailure(RuntimeError):
    """A run that could not go on although its input was fine (one line; exit status ``EXIT_RUN``)."""

    exit_code = EXIT_RUN


class BudgetSpent(Exception):
    """The time budget (``--max-seconds``) ran out at a safe point; finished work is on disk."""

    exit_code = EXIT_BUDGET
