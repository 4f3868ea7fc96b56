"""The errors a user is meant to see as one line instead of a traceback.

`InputError`: a flag, parameter, file or environment variable is unusable; the message names
it (exit 2, before anything runs). `RunError`: the run started and failed for a reason that is
not a bug (a node died, a state became non-finite); the message says what and where the
recorded data was kept (exit 1). Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: the message names the flag, key or file (and the file it came from)."""


class RunError(RuntimeError):
    """The run could not complete (a node failed, a transport problem); the message says why."""


class NumericalInstability(RunError):
    """A plant state became non-finite: the parameters make the run numerically unstable."""

    def __init__(self, state: str, t: float, value: float):
        self.state, self.t, self.value = state, t, value
        super().__init__(f"the plant state '{state}' became {value} at t = {t:.3f} s: the parameters make "
                         "the simulation numerically unstable (a time constant too small for the tick?)")
