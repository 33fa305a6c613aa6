"""The error a user can fix, and how any such error is said on one line."""

from __future__ import annotations

import signal


class UserError(Exception):
    """An error in what the user asked for; printed as one line, exit status 2."""


class RunWarning(UserWarning):
    """A run that finished but whose result needs a word (e.g. no frame gave a light estimate);
    the CLI prints it as one line."""


class Stopped(KeyboardInterrupt):
    """A run stopped by a signal (SIGINT, SIGTERM, SIGHUP): handled as Ctrl-C is, so the frames
    done so far are kept. `signum` is the signal; the message says which."""

    WORDS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated (SIGTERM)",
             signal.SIGHUP: "hung up (SIGHUP)"}

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(self.WORDS.get(self.signum, f"stopped by signal {self.signum}"))


def one_line(e: BaseException, text: str | None = None) -> str:
    """The error's message and its notes (core.frames.keep_partial: what was kept) on one line;
    an OSError as "PATH: reason" (not "[Errno 20] Not a directory: 'PATH'")."""
    if text is None:
        text = str(e)
        if isinstance(e, OSError) and e.filename is not None and e.strerror:
            text = f"{e.filename}: {e.strerror.lower()}"
            if e.filename2 is not None:
                text += f" ({e.filename2})"
    return "; ".join([text, *getattr(e, "__notes__", [])])
