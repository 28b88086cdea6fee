"""What the sub-commands share: the ``-o/--output`` option (old spellings kept
as hidden aliases), creating an output's folder, writing a file atomically,
the "wrote PATH" line on stderr, (:class:`Status`, from the engine) a
status line for long work, :func:`check_writable` (every output checked
before the work starts) and :func:`safe` (strings read from files, escaped
before they reach a terminal)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import click

from rtobjax.atomic import write_text_atomic
from rtobjax.errors import InputError, safe
from rtobjax.sweeping.engine import Status

__all__ = [
    "AliasOption",
    "output_option",
    "check_writable",
    "make_parent",
    "write_text_atomic",
    "wrote",
    "safe",
    "Status",
]


class AliasOption(click.Option):
    """A click option some of whose spellings (``hidden_aliases``) still work
    but are left out of ``--help`` and of error messages."""

    def __init__(self, *args, hidden_aliases=(), **kwargs):
        self.hidden_aliases = tuple(hidden_aliases)
        super().__init__(*args, **kwargs)

    def _visible(self, fn, *args):
        saved = self.opts
        self.opts = [o for o in self.opts if o not in self.hidden_aliases] or saved
        try:
            return fn(*args)
        finally:
            self.opts = saved

    def get_help_record(self, ctx):
        return self._visible(super().get_help_record, ctx)

    def get_error_hint(self, ctx):
        return self._visible(super().get_error_hint, ctx)


def output_option(help: str, metavar: str, *, aliases=(), name: str = "output", **kwargs):
    """``-o/--output`` (plus hidden ``aliases`` such as ``--out``) as a click decorator."""
    return click.option(
        "-o",
        "--output",
        *aliases,
        name,
        cls=AliasOption,
        hidden_aliases=aliases,
        metavar=metavar,
        help=help,
        **kwargs,
    )


def check_writable(path, opt: str = "--output", *, folder: bool = False) -> Path:
    """Check, before any work, that ``path`` can be written: InputError (one
    line naming ``opt``) when it names a folder (an existing one, or a name
    ending in ``/``) but a file is expected, when a folder above it is a file,
    or when the nearest existing folder above it is read-only (permissions or
    a read-only file system: ``access(2)`` reports EROFS even to root).
    ``folder``: ``path`` is a folder to create or fill. Creates nothing."""
    text = os.fspath(path)
    p = Path(text)
    if not folder:
        if text.endswith(("/", os.sep)) or (os.altsep and text.endswith(os.altsep)):
            raise InputError(f"{opt} {text}: ends with '/', a folder name; expected a file name")
        if p.is_dir():
            raise InputError(f"{opt} {text}: is a folder; expected a file name")
    elif p.exists() and not p.is_dir():
        raise InputError(f"{opt} {text}: is a file; expected a folder")
    here = (p if folder and p.is_dir() else p.parent).absolute()
    while not here.exists():
        if here.is_symlink():  # a dangling link: creating the folder fails
            raise InputError(f"{opt} {text}: {here} is a broken symbolic link")
        here = here.parent
    if not here.is_dir():
        want = p if folder else p.parent
        raise InputError(f"{opt} {text}: cannot create folder {want} ({here} is a file, not a folder)")
    if not os.access(here, os.W_OK | os.X_OK):
        ro = False
        try:
            ro = bool(os.statvfs(here).f_flag & os.ST_RDONLY)
        except (OSError, AttributeError):
            pass
        why = os.strerror(errno.EROFS) if ro else os.strerror(errno.EACCES)
        raise InputError(f"{opt} {text}: cannot write in folder {here} ({why})")
    return p


def make_parent(path, opt: str = "--output") -> Path:
    """Create the missing folders above ``path`` (as users expect of an output
    path); InputError naming ``opt`` when ``path`` is a folder or the folders
    cannot be made. Call it once every input is validated."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{opt} {path}: is a folder; expected a file name")
    parent = p.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{opt} {path}: cannot create folder {parent} ({e.strerror or e})") from None
    return p


def wrote(path, detail: str = "") -> None:
    """The line every command prints on stderr for each file or folder it wrote."""
    click.echo(f"wrote {path}" + (f" ({detail})" if detail else ""), err=True)
