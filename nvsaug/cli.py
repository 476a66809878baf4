"""The ``nvsaug`` command line: one typer app; each stage registers its own subcommands.

A stage module ``nvsaug/<stage>/cli.py`` defines ``register(app: typer.Typer) -> None``.
``render-views`` is also installed as its own console script (``render_views_entry``).

The one error boundary (:class:`_Boundary`) is here: a known failure (:class:`nvsaug.errors.NvsaugError`,
an OS error on a path, a bad option) prints one line and exits 2; anything else is a bug and prints one
line plus a hint to rerun with ``--debug`` (or ``NVSAUG_DEBUG=1``), which shows the traceback.
"""

from __future__ import annotations

import importlib
import os
from typing import Optional

import sys
from typing import Any

import typer
from typer.core import TyperGroup

from nvsaug.errors import NvsaugError

_state = {"debug": False}
# typer ships its own click: take its exception classes from typer's public BadParameter
_UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")
_PASS = (typer.Exit, typer.Abort, getattr(sys.modules[_UsageError.__module__], "NoArgsIsHelpError", typer.Exit))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class _Boundary(TyperGroup):
    """Runs every command inside the one error boundary."""

    def invoke(self, ctx: Any):
        try:
            return super().invoke(ctx)
        except _PASS:
            raise
        except _UsageError as e:
            cmd = ctx.invoked_subcommand
            where = f"nvsaug {cmd}" if cmd else "nvsaug"
            typer.echo(f"{where}: {_one_line(e.format_message())} (see `{where} --help`)", err=True)
            raise typer.Exit(2) from None
        except (NvsaugError, OSError) as e:
            if _state["debug"]:
                raise
            typer.echo(f"nvsaug {ctx.invoked_subcommand} failed: {_one_line(e)}", err=True)
            raise typer.Exit(2) from None
        except Exception as e:  # noqa: BLE001 - the boundary: anything else is a bug
            if _state["debug"]:
                raise
            msg = _one_line(e) or "(no message)"
            typer.echo(f"nvsaug {ctx.invoked_subcommand}: unexpected error {type(e).__name__}: {msg[:300]}; "
                       "rerun with --debug for the traceback", err=True)
            raise typer.Exit(1) from None


class _App(typer.Typer):
    """The typer app; run as a console script it accepts ``--debug`` anywhere on the line."""

    def __call__(self, *args, **kwargs):
        if not args and "args" not in kwargs:
            sys.argv = [sys.argv[0], *_hoist_debug(sys.argv[1:])]
        return super().__call__(*args, **kwargs)


def _hoist_debug(args: list[str]) -> list[str]:
    """``--debug`` anywhere on the line (``nvsaug qa ... --debug``) counts as the global flag."""
    return (["--debug"] if "--debug" in args else []) + [a for a in args if a != "--debug"]


app = _App(cls=_Boundary, add_completion=False, no_args_is_help=True, pretty_exceptions_show_locals=False,
                  help="nvsaug: turn one underwater mapping run into an augmented training set.")


@app.callback()
def _options(
    debug: bool = typer.Option(False, "--debug", envvar="NVSAUG_DEBUG",
                               help="show the traceback of an unexpected error (any position on the line)"),
    max_image_pixels: Optional[float] = typer.Option(
        None, "--max-image-pixels", envvar="NVSAUG_MAX_IMAGE_PIXELS",
        help="refuse images whose decoded size exceeds this many pixels (default 100e6), checked from the header"),
) -> None:
    """nvsaug: turn one underwater mapping run into an augmented training set."""
    _state["debug"] = bool(debug)
    if max_image_pixels is not None:
        os.environ["NVSAUG_MAX_IMAGE_PIXELS"] = str(int(max_image_pixels))


# Stage modules whose ``register`` adds commands (each keeps its heavy imports inside the commands).
STAGE_CLIS = [
    "nvsaug.datasets_cli",
    "nvsaug.synth.cli",
    "nvsaug.ingest.cli",
    "nvsaug.recon.cli",
    "nvsaug.render.cli",
    "nvsaug.posegen.cli",
    "nvsaug.augment.cli",
    "nvsaug.qa.cli",
    "nvsaug.trainers.cli",
    "nvsaug.trainers.fuse_cli",
]

for _mod in STAGE_CLIS:
    importlib.import_module(_mod).register(app)


def render_views_entry() -> None:
    """Console script ``render-views`` = ``nvsaug render-views``."""
    sys.argv = [sys.argv[0], "render-views", *sys.argv[1:]]
    app()


if __name__ == "__main__":
    app()
