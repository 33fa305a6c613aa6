"""The errors a user can fix, one class per kind of input; the command line says each on one line
(exit status 2). They live here, apart from the code that raises them, so that catching them
loads nothing else."""

from __future__ import annotations


class ConfigError(ValueError):
    """Invalid configuration; the message names the key and the file."""


class FrameError(ValueError):
    """Bad input data (file, frame, key named in the message)."""


class SensorError(RuntimeError):
    """A live sensor cannot be opened or stopped delivering frames. The message is one line that
    names the backend, what was looked for, and what to check (the CLI prints it, exit status 2)."""
