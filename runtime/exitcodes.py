"""The ``fleet`` command's exit codes, one set for every subcommand (see README.md)."""

EXIT_OK = 0
"""Success."""
EXIT_FAIL = 1
"""A run (or a campaign's case) did not do what was asked; warnings under ``--strict``."""
EXIT_INVALID = 2
"""Invalid input: one line naming the field (``runtime.errors.FleetError``)."""
EXIT_RECORDING = 3
"""The run went on, its recording did not (disk full, I/O error); see runtime.agent."""
EXIT_INTERRUPTED = 130
"""Ctrl-C or SIGTERM; the run directory is still written."""
