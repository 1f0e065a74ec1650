"""One-line command-line errors, shared by every ``kintsugi`` command group.

The pattern every command follows:

1. validate options and input files first, with the cheap checks here (:func:`require_extra`,
   :func:`require_file`, :func:`require_dir`, :func:`parse_int_list`, :func:`parse_workers`), before
   importing MuJoCo, torch or Ray;
2. check every output the command will write with :func:`check_output`, also before the work: an output
   that exists is refused unless ``--force`` (:data:`FORCE`) is given, and one that cannot be created
   (``--out-dir /proc/nope``) is refused at once.  Side files derive from the output the user named,
   never from a fixed folder, so no default writes over a shipped file under ``data/`` or ``reports/``;
3. run the library call inside ``with one_line_errors():``, which turns the library's input errors
   (:class:`CliInputError`, :class:`~kintsugi_stats.tables.TableValidationError`, ``ValueError``,
   ``FileNotFoundError``, …) into one ``error: …`` line on stderr and exit code 2.

Option parsing errors of Click/Typer (a bad ``--executor`` choice, a non-integer, a missing option) are
printed in the same ``error: …`` form by :class:`OneLineErrorGroup`, the root command class of
:mod:`kintsugi_sim.cli`; it also formats ``--help`` with Click's plain formatter, which wraps at the
terminal width without cutting option names or swallowing bracketed text.

Set ``KINTSUGI_TRACEBACK=1`` to get the full traceback instead (for debugging a library error).
"""

from __future__ import annotations

import importlib.util
import os
import re
import sys
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any, NoReturn

import typer
from typer._click import exceptions as click_exceptions  # Typer >= 0.20 vendors its own Click
from typer.core import TyperGroup

from kintsugi_stats.layout import PARQUET

__all__ = [
    "CliInputError", "EXIT_BAD_INPUT", "FORCE", "OneLineErrorGroup", "check_output", "echo_error", "fail",
    "one_line_errors", "parse_int_list", "parse_workers", "require_dir", "require_extra", "require_file",
    "require_writable", "usage_message",
]

#: Exit code of every bad-input error (Click's usage-error code).
EXIT_BAD_INPUT = 2
#: Install hint per optional extra of ``pyproject.toml``.
_EXTRA_HINT = {
    "sim": 'pip install -e ".[sim]"',
    "rl": 'pip install -e ".[sim,rl]"',
    "ray": 'pip install -e ".[ray]"',
    "vla": 'pip install -e ".[sim,vla]"',
}


class CliInputError(ValueError):
    """Bad user input found by a command (an option value, a file, a field); the message names it."""


def _one_line(message: str) -> str:
    return "; ".join(part.strip() for part in str(message).splitlines() if part.strip())


def echo_error(message: str) -> None:
    """Print ``error: <message>`` as one line on stderr: the one error format of every command."""
    typer.echo(f"error: {_one_line(message)}", err=True)


def fail(message: str, code: int = EXIT_BAD_INPUT) -> NoReturn:
    """Print ``error: <message>`` as one line on stderr and exit with ``code`` (default 2; no traceback)."""
    echo_error(message)
    raise typer.Exit(code=code)


#: The ``--force`` option of every command that writes outputs (``force: bool = FORCE``).
FORCE = typer.Option(False, "--force", help="Replace outputs that already exist (refused without it).")


def _nearest_existing(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def require_writable(path: Path, option: str) -> Path:
    """Fail unless ``path`` (a file or folder to write) can be created: its nearest existing ancestor must be
    a folder this process can create files in (probed with an anonymous temporary file, removed at once).

    Run before the work, so ``--out-dir /proc/nope`` fails at the start, not after an hour of simulation.
    """
    path = Path(path)
    if path.exists():
        target = path if path.is_dir() else path.parent
    else:
        target = _nearest_existing(path.parent)
        if not target.is_dir():
            fail(f"{option}: cannot create {path}: {target} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=target):
            pass
    except OSError as err:
        fail(f"{option}: cannot write {path}: {target} is not writable ({err.strerror or err})")
    return path


def check_output(path: Path, option: str, force: bool, *, what: str = "") -> Path:
    """The one check of an output path, before the work: refuse it if it exists (unless ``force``), and
    refuse it if it cannot be written (:func:`require_writable`).

    Parameters
    ----------
    path : Path
        A file or folder the command will write.
    option : str
        The option that names it (or from whose value it derives), e.g. ``"--out"``.
    force : bool
        The command's ``--force``: an existing output is then replaced.
    what : str, optional
        How a derived side file is described (e.g. ``"campaign record"``), shown before the path.
    """
    path = Path(path)
    label = f"{what} {path}" if what else str(path)
    if path.exists() and not force:
        fail(f"{option}: {label} already exists; pass --force to replace it, or name another output")
    return require_writable(path, option)


def _input_error_types() -> tuple[type[BaseException], ...]:
    # Imported here, not at module import, so `kintsugi --help` does not load pandas/pandera.
    from kintsugi_stats.tables import TableValidationError

    return (CliInputError, TableValidationError, FileNotFoundError, NotADirectoryError, IsADirectoryError,
            PermissionError, ValueError, KeyError)


class one_line_errors:  # noqa: N801 - used as a context manager: ``with one_line_errors(): ...``
    """Context manager: input errors raised inside become one ``error:`` line and exit code 2.

    Parameters
    ----------
    context : str, optional
        Prefix naming what was being done (e.g. ``"reading data/snapshots.parquet"``).
    *extra_types : exception classes
        Further exception types that mean bad input here (e.g. a store that belongs to another campaign).
    """

    def __init__(self, context: str | None = None, *extra_types: type[BaseException]) -> None:
        self.context = context
        self.extra_types = extra_types

    def __enter__(self) -> one_line_errors:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> bool:
        if exc is None or os.environ.get("KINTSUGI_TRACEBACK") == "1":
            return False
        if isinstance(exc, (*_input_error_types(), *self.extra_types)):
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            fail(f"{self.context}: {message}" if self.context else str(message))
        return False


def _find_spec(module: str) -> Any:
    try:
        return importlib.util.find_spec(module)
    except (ImportError, ValueError):  # a broken or half-removed install counts as missing
        return None


def require_extra(extra: str, *modules: str, command: str = "this command") -> None:
    """Fail with the install command of ``extra`` unless every module in ``modules`` is importable.

    Uses :func:`importlib.util.find_spec`, which locates a package without importing it.
    """
    missing = [m for m in modules if _find_spec(m) is None]
    if missing:
        hint = _EXTRA_HINT.get(extra, f'pip install -e ".[{extra}]"')
        fail(f"{command} needs {', '.join(missing)} (the '{extra}' extra), which is not installed; "
             f"install it with: {hint}")


def require_file(path: Path, what: str) -> Path:
    """Fail unless ``path`` is an existing file (or a parquet dataset folder when it ends in ``.parquet``)."""
    path = Path(path)
    if not path.exists():
        fail(f"{what}: {path} does not exist")
    if path.is_dir() and path.suffix != PARQUET:
        fail(f"{what}: {path} is a folder, expected a file")
    return path


def require_dir(path: Path, what: str) -> Path:
    """Fail unless ``path`` is an existing folder."""
    path = Path(path)
    if not path.is_dir():
        fail(f"{what}: folder {path} does not exist")
    return path


def parse_int_list(text: str, option: str, minimum: int = 1, increasing: bool = False) -> tuple[int, ...]:
    """Comma-separated integers (e.g. ``"5,15,30"``), each ``>= minimum``; fail naming ``option`` otherwise."""
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        fail(f"{option} must be comma-separated integers, got {text!r}")
    low = [v for v in values if v < minimum]
    if low:
        fail(f"{option} values must be >= {minimum}, got {low} in {text!r}")
    if increasing and any(b <= a for a, b in zip(values, values[1:])):
        fail(f"{option} must be strictly increasing, got {text!r}")
    return values


def parse_workers(text: str, option: str = "--workers") -> int | None:
    """``"auto"`` → ``None`` (the machine's CPUs), else a positive integer; 0 and negatives are rejected."""
    if text.strip().lower() == "auto":
        return None
    try:
        value = int(text)
    except ValueError:
        fail(f"{option} must be a positive integer or 'auto', got {text!r}")
    if value < 1:
        fail(f"{option} must be a positive integer or 'auto', got {value}")
    return value


def usage_message(text: str) -> str:
    """Click's usage-error text in the form of :func:`fail`'s messages: the option first, unquoted.

    ``Invalid value for '--executor': 'bogus' is not one of …`` becomes ``--executor: 'bogus' is not one
    of …``; ``Missing option '--seed'.`` becomes ``--seed: missing (a required option)``.
    """
    def unquoted(names: str) -> str:
        return names.replace("'", "").replace('"', "")

    text = _one_line(text)
    invalid = re.match(r"Invalid value for (.+?): (.*)$", text)
    if invalid:
        return f"{unquoted(invalid.group(1))}: {re.sub(r'^Value error, ', '', invalid.group(2))}"
    missing = re.match(r"Missing (option|argument|parameter) (.+?)\.?$", text)
    if missing:
        return f"{unquoted(missing.group(2))}: missing (a required {missing.group(1)})"
    return text


class OneLineErrorGroup(TyperGroup):
    """Root command class: Click usage errors (bad choice, bad type, missing option) as one ``error:`` line
    (:func:`usage_message`), exit 2.

    ``no_args_is_help`` still prints the help text.
    """

    def main(self, args: Any = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        try:
            rv = super().main(args=args, prog_name=prog_name, complete_var=complete_var, standalone_mode=False,
                              **extra)
        except click_exceptions.NoArgsIsHelpError as err:
            typer.echo(err.ctx.get_help() if err.ctx is not None else err.format_message())
            sys.exit(EXIT_BAD_INPUT)
        except click_exceptions.UsageError as err:
            echo_error(usage_message(err.format_message()))
            sys.exit(EXIT_BAD_INPUT)
        except typer.Abort:
            echo_error("aborted")
            sys.exit(1)
        except click_exceptions.ClickException as err:
            echo_error(err.format_message())
            sys.exit(err.exit_code)
        if not standalone_mode:
            return rv
        sys.exit(rv if isinstance(rv, int) else 0)
