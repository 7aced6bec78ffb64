"""The ``samara`` command line: one click group, one lazily loaded module per command.

Command modules live in :mod:`samara_cli.commands`; each defines a click command ``cmd``
and imports numpy/scipy/pyarrow only inside its function body, so ``samara --help``
and ``samara STAGE --help`` stay fast.

Errors: a :class:`~samara_cli.errors.SamaraError` becomes one line
``samara: error: FILE: message`` on stderr and exit status 1; usage errors are click's
(exit 2); ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import importlib
import sys

import click

#: command name -> (module, one-line help shown by ``samara --help`` without importing it)
COMMANDS: dict[str, tuple[str, str]] = {
    "ingest": ("samara_cli.commands.ingest", "Read a raw marker log into a markers table (SI, z-up, θ0)."),
    "pose": ("samara_cli.commands.pose", "Least-squares rigid fit per frame: CG position, orientation, quality."),
    "velocity": ("samara_cli.commands.velocity", "Central-difference velocity, acceleration, ψ_w, β, Ω."),
    "flap": ("samara_cli.commands.flap", "Per-revolution flap harmonics β0, β1s, β1c and CG velocity."),
    "trim": ("samara_cli.commands.trim", "Virtual-body states, helical turn, steady segments, trim."),
    "sysid": ("samara_cli.commands.sysid", "Identify ẋ = Ax + Bu: stepwise, equation error, output error."),
    "run": ("samara_cli.commands.run", "Every stage on one raw log into a folder."),
    "campaign": ("samara_cli.commands.campaign", "Every flight of a folder of logs into its run folder, on all cores."),
    "report": ("samara_cli.commands.report", "HTML report with the note's figures for a run folder."),
    "export": ("samara_cli.commands.export", "One Foxglove-ready MCAP of a run folder."),
    "validate": ("samara_cli.commands.validate", "Predict other flights with an identified model held fixed: fits, verdicts."),
    "frequency": ("samara_cli.commands.frequency", "Frequency responses (composite windows, coherence) and Bode figures."),
    "steer": ("samara_cli.commands.steer", "Steer the turn centre with θ0 alone: turn map, drift per cycle, a planned schedule."),
    "simulate": ("samara_cli.commands.simulate", "Synthetic flights with known truth, in any log format."),
    "design": ("samara_cli.commands.design", "Plan the next flight's θ0 excitation from the current model (multisine)."),
    "info": ("samara_cli.commands.info", "Schema, rows, units, provenance and summary of an artifact."),
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported only when used."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, _ = COMMANDS[name]
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:  # a command not built yet
            if e.name == module:
                return None
            raise
        return mod.cmd

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, helptext) for name, (_, helptext) in COMMANDS.items()]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show the full traceback on errors.")
@click.version_option(package_name="samara", message="%(prog)s %(version)s")
@click.pass_context
def group(ctx: click.Context, debug: bool) -> None:
    """samara: motion-capture logs of a robotic samara -> a validated linear flight model.

    Every stage is `samara STAGE INPUT... -o OUTPUT`; the output format follows the
    extension (.parquet or .mcap), and every stage reads both.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def entry() -> None:
    """The ``samara`` executable (and ``python -m samara_cli``): :func:`main` in a process of
    its own.

    pyarrow imports pandas, when it is installed, on its first array conversion (~0.25 s, more
    than some stages take); the command line never uses pandas, so a process that has not
    imported it yet marks it unavailable. Library callers of :func:`main` (tests, notebooks)
    are not affected.
    """
    if "pandas" not in sys.modules:
        sys.meta_path.insert(0, _NoPandas())
    main()


class _NoPandas:
    """Import finder: ``import pandas`` raises ImportError (as if it were not installed)."""

    def find_spec(self, name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ModuleNotFoundError(f"No module named {name!r} (the samara command line does not use it)",
                                      name=name)
        return None


def debug_first(args: list[str]) -> list[str]:
    """``samara STAGE ... --debug`` as ``samara --debug STAGE ...``: the group option may be given
    anywhere before a ``--`` separator."""
    end = args.index("--") if "--" in args else len(args)
    if "--debug" not in args[:end]:
        return args
    return ["--debug"] + [a for a in args[:end] if a != "--debug"] + args[end:]


def help_width() -> int:
    """The width click gives help and usage text, ``max(min(columns, 80) - 2, 50)``, with the
    columns found as :func:`shutil.get_terminal_size` finds them (``$COLUMNS``, else the terminal
    of stdout, else 80) — without importing :mod:`shutil` (and bz2, lzma through it), which
    click does for every help page: ~3 ms of a ``--help`` that must stay under 0.1 s."""
    import os

    try:
        columns = int(os.environ["COLUMNS"])
    except (KeyError, ValueError):
        columns = 0
    if columns <= 0:
        try:
            columns = os.get_terminal_size(sys.__stdout__.fileno()).columns  # type: ignore[union-attr]
        except (AttributeError, ValueError, OSError):
            columns = 0
        columns = columns or 80
    return max(min(columns, 80) - 2, 50)


def main(argv: list[str] | None = None) -> None:
    """Entry point: runs the group and maps errors to exit statuses."""
    import os

    # The stages work on elementwise arrays and many small matrices: BLAS threads only
    # contend (output error measured 3-4x slower with two threads on this 2-core machine),
    # and `make -j2` runs two stages side by side. Set before numpy is imported.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from samara_cli.errors import SamaraError

    args = list(sys.argv[1:] if argv is None else argv)
    args = debug_first(args)
    debug = bool(args) and args[0] == "--debug"
    try:
        group.main(args=args, prog_name="samara", standalone_mode=False, terminal_width=help_width())
    except click.exceptions.Abort:
        click.echo("samara: aborted", err=True)
        sys.exit(130)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except SamaraError as e:
        if debug:
            raise
        click.echo(f"samara: error: {e.one_line()}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        click.echo("samara: interrupted", err=True)
        sys.exit(130)
    except BrokenPipeError:
        sys.exit(0)
    except Exception as e:  # a bug of ours: still one line unless --debug
        if debug:
            raise
        click.echo(f"samara: internal error: {type(e).__name__}: {e} (rerun with --debug for the traceback)", err=True)
        sys.exit(3)
    sys.exit(0)
