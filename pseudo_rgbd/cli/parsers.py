"""What the commands' parsers share: a sub-command, its help and what runs it, added in one call."""

from __future__ import annotations

import argparse


def add_command(subparsers, name: str, func, help: str, description: str | None = None) -> argparse.ArgumentParser:
    """Add the sub-command ``name`` to ``subparsers``, run by ``func(args)`` (which returns the exit code).
    ``help`` is its line in the parent's list of commands; ``description``, the text atop its own --help, is
    ``func``'s docstring unless given (argparse re-wraps it).  Returns its parser, for the options."""
    p = subparsers.add_parser(name, help=help, description=func.__doc__ if description is None else description)
    p.set_defaults(func=func)
    return p
