"""User-facing input errors.

Anything a user can get wrong (a sweep file, a CLI option, an HDF5 file, a
loop file) raises :class:`InputError`, which carries its parts: ``source``
(the file, or ``None``), ``field`` (the key or option, or ``None``) and
``message`` (what is wrong). ``str(e)`` is the one line ``source: field:
message``; the CLI prints it as ``rtobjax: error: ...`` and exits with status
2. Callers that know more context re-address an error with :meth:`within`
and :meth:`in_source` instead of re-parsing its text. It subclasses
``ValueError`` so library callers can catch either.
"""

from __future__ import annotations

__all__ = ["InputError", "safe"]


def safe(text, keep: str = "\n\t") -> str:
    """``text`` with every non-printable character (ESC, BEL, the other C0/C1
    controls, unassigned or format code points) except those in ``keep``
    escaped as Python does (``\\x1b``, ``\\u200b``): strings read from files
    (an atlas's attributes, a sweep's names) printed on a terminal or written
    into a report cannot carry terminal escape sequences. Idempotent."""
    s = str(text)
    if s.isprintable():
        return s
    return "".join(c if c in keep or c.isprintable() else repr(c)[1:-1] for c in s)


def _one_line(text) -> str:
    return safe(" ".join(str(text).split()), keep="")


class InputError(ValueError):
    """Bad user input; ``str(e)`` is one line naming the file/field/option."""

    def __init__(self, message: str, *, field: str | None = None, source: str | None = None):
        self.message = _one_line(message)
        self.field = field
        self.source = source
        super().__init__(safe(": ".join(str(x) for x in (source, field, self.message) if x), keep=""))

    def within(self, prefix: str, sep: str = ".") -> InputError:
        """The same error with ``field`` prefixed (``t_end`` -> ``options.time.t_end``);
        an error without a field gets ``prefix`` as its field."""
        field = f"{prefix}{sep}{self.field}" if self.field else prefix
        return InputError(self.message, field=field, source=self.source)

    def renamed(self, field: str) -> InputError:
        """The same error about another field name (``n_steps`` -> ``--n-steps``)."""
        return InputError(self.message, field=field, source=self.source)

    def in_source(self, source: str) -> InputError:
        """The same error attributed to ``source`` (a file) if it names none yet."""
        return self if self.source else InputError(self.message, field=self.field, source=source)
