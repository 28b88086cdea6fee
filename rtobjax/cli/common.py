"""What the sub-commands share: the ``-o/--output`` option (old spellings kept
as hidden aliases), creating an output's folder, writing a file atomically,
the "wrote PATH" line on stderr and (:class:`Status`, from the engine) a
status line for long work."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import click

from rtobjax.errors import InputError
from rtobjax.sweeping.engine import Status

__all__ = ["AliasOption", "output_option", "make_parent", "write_text_atomic", "wrote", "Status"]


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


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to ``path`` so that it appears complete or not at all."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=str(p.parent))
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def wrote(path, detail: str = "") -> None:
    """The line every command prints on stderr for each file or folder it wrote."""
    click.echo(f"wrote {path}" + (f" ({detail})" if detail else ""), err=True)
