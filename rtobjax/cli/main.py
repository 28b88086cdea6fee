"""The ``rtobjax`` command line. Each sub-command lives in its own module
(``rtobjax/cli/*.py``) and only consumes library results; this module wires them up
and turns every input error into one line on stderr with exit status 2."""

from __future__ import annotations

import signal
import sys

import click

from rtobjax import __version__
from rtobjax.errors import InputError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rtobjax")
@click.option(
    "--no-compile-cache",
    is_flag=True,
    help="Do not keep compiled kernels on disk (default: ~/.cache/rtobjax; RTOBJAX_COMPILE_CACHE=off or a folder).",
)
def cli(no_compile_cache):
    """Stability atlases of RTOB/DOB force controllers (JAX)."""
    from rtobjax.cli.cache import enable

    enable(not no_compile_cache)


def _register():
    from rtobjax.cli import (  # noqa: F401  (each module adds its commands to `cli`)
        bench,
        guidelines,
        plot,  # noqa: F401  (rtobjax plot, rtobjax paper)
        point,
        simulate,
        sweep,
        tune,
    )


# click >= 8.2 raises this for a group called without a command
_NO_ARGS = getattr(click.exceptions, "NoArgsIsHelpError", ())


def main(argv=None):
    """Entry point: one-line errors, exit 2 on bad input."""
    _register()
    if hasattr(signal, "SIGXFSZ"):
        # past a file-size limit (ulimit -f) write() then fails with EFBIG, which the
        # journal reports in one line, instead of the signal killing the process
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        args = list(sys.argv[1:] if argv is None else argv)
        rv = cli.main(args=args, prog_name="rtobjax", standalone_mode=False, obj={"argv": args})
    except InputError as e:
        click.echo(f"rtobjax: error: {e}", err=True)
        sys.exit(2)
    except _NO_ARGS as e:  # bare `rtobjax`: the help, not an error
        click.echo(e.ctx.get_help() if getattr(e, "ctx", None) else e.format_message())
        return 0
    except click.exceptions.Abort:
        click.echo("rtobjax: aborted", err=True)
        sys.exit(130)
    except click.ClickException as e:
        msg = " ".join(e.format_message().split())
        click.echo(f"rtobjax: error: {msg}", err=True)
        sys.exit(e.exit_code if e.exit_code else 2)
    if isinstance(rv, int) and rv:
        sys.exit(rv)
    return rv
