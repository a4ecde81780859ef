"""The ``robotmpc`` command line: parses options into the library's records and calls it.

Each command group is a module of this package with a ``register(commands)`` function that
adds its subcommands; modules are found automatically, so a new command is a new file.
Handlers return the exit code: 0 success, 1 a solve or run that did not succeed,
2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Callable, Sequence
from importlib import metadata

from robotmpc.cli.common import EXIT_FAILED, EXIT_USAGE, UsageError, _Parser
from robotmpc.errors import ConfigError

__all__ = ["build_parser", "main"]


def installed_version() -> str:
    """robotmpc's version as installed (pyproject.toml is the one place that says it)."""
    try:
        return metadata.version("robotmpc")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every command module's subcommands."""
    parser = _Parser(prog="robotmpc", description="Optimal control and NMPC of robot arms.")
    parser.add_argument("--version", action="version", version=f"robotmpc {installed_version()}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    modules = []
    for info in pkgutil.iter_modules(__path__):
        if info.name.startswith("_") or info.name == "common":
            continue
        modules.append(importlib.import_module(f"{__name__}.{info.name}"))
    for module in sorted(modules, key=lambda m: (getattr(m, "ORDER", 100), m.__name__)):
        module.register(commands)
    return parser


def _one_line(message: str) -> str:
    """An error message as one line, also when it quotes input with line breaks."""
    return message.replace("\r", "\\r").replace("\n", "\\n")


def _os_error_line(exc: OSError) -> str:
    """The one line for an OSError that no check caught (a last resort: checks name the option)."""
    where = f"`{exc.filename}`: " if exc.filename is not None else ""
    return _one_line(f"robotmpc: error: {where}{exc.strerror or exc}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``robotmpc`` console script."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        logging.basicConfig(
            level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        handler: Callable[[argparse.Namespace], int] = args.handler
        return handler(args)
    except UsageError as exc:
        print(_one_line(str(exc)), file=sys.stderr)
        return EXIT_USAGE
    except ConfigError as exc:
        print(_one_line(f"robotmpc: error: {exc}"), file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # e.g. `robotmpc ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILED
    except OSError as exc:  # inputs are checked before any work: this is a write that failed after it
        print(_os_error_line(exc), file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("robotmpc: interrupted", file=sys.stderr)
        return 130
