"""User-facing input errors.

Anything a user can get wrong (a sweep file, a CLI option, an HDF5 file) raises
:class:`InputError` with a one-line message that names the file, the field or
option, and what is wrong. The CLI prints it as ``rtobjax: error: ...`` and
exits with status 2. It subclasses ``ValueError`` so library callers can catch
either.
"""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input; ``str(e)`` is one line naming the file/field/option."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))
