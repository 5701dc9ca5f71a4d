"""The package's own error base: an expected failure with a message that says what and where.

Every error the package raises on purpose (a bad file, a solve that did not converge, a bag
it cannot read) derives from `HapticsubError`, so that the command-line tool and the nodes
print it as one line and exit non-zero; any other exception is a bug and keeps its
traceback.
"""


class HapticsubError(Exception):
    """An expected failure; `str(exc)` is the whole message a user needs."""


class InputError(HapticsubError, ValueError):
    """A value outside what a function allows (the message names it and what is allowed)."""
