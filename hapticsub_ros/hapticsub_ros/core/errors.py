"""The package's own error base: an expected failure with a message that says what and where.

Every error the package raises on purpose (a bad file, a solve that did not converge, a bag
it cannot read) derives from `HapticsubError`, so that the command-line tool and the nodes
print it as one line and exit non-zero; any other exception is a bug and keeps its
traceback.
"""
import reprlib


class HapticsubError(Exception):
    """An expected failure; `str(exc)` is the whole message a user needs."""


class InputError(HapticsubError, ValueError):
    """A value outside what a function allows (the message names it and what is allowed)."""


SHOWN_CHARS = 80    # the most of a value an error message prints


class _Bounded(reprlib.Repr):
    """reprlib's repr, two levels and four items a level deep: a value a YAML alias bomb
    built (nine lists of nine, shared by reference: 9^9 items once walked) prints after
    looking at some twenty of them."""

    def __init__(self):
        super().__init__()
        self.maxlevel = 2
        self.maxlist = self.maxtuple = self.maxset = self.maxfrozenset = self.maxdict = 4
        self.maxdeque = self.maxarray = 4
        self.maxstring = self.maxother = self.maxlong = SHOWN_CHARS

    def repr_int(self, x, level):
        # repr of an int over 4300 decimal digits raises (YAML builds one from 0x...).
        if x.bit_length() > 256:
            return f'<an integer of {x.bit_length()} bits>'
        return super().repr_int(x, level)


def shown(value, limit=SHOWN_CHARS):
    """repr(value) for an error message: one line, at most `limit` characters, walking no
    deeper into a container than it prints."""
    text = _Bounded().repr(value)
    return text if len(text) <= limit else f'{text[:limit - 3]}...'
