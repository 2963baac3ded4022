"""Entry point of the `pseudo-rgbd` console script.

Each command lives in ``pseudo_rgbd/cli/cmd_<name>.py`` exposing ``register(subparsers)``,
which adds its parser and sets ``func`` (called with the parsed args, returns an exit code).
User errors (PseudoRGBDError) are printed as one line without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import PseudoRGBDError

TORCH_EXTRA = "train"  # the optional dependency group with torch (pyproject.toml)
COMMANDS = ["run", "demo", "train", "adapt", "export", "depth", "eval", "synth", "vocab", "rectify", "map", "bench",
            "calibrate"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pseudo-rgbd",
        description="Monocular video -> trajectory + dense map (SC-Depth + Pseudo-RGBD SLAM).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        modname = f"{__package__}.cmd_{name}"
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue  # command not built in this version
            raise
        mod.register(sub)
    return parser


_PATH_ERRORS = ((FileExistsError, "exists and is not a folder (expected a folder, or a path that does not exist)"),
                (NotADirectoryError, "a part of this path is a file, not a folder"),
                (IsADirectoryError, "is a folder (expected a file)"),
                (PermissionError, "permission denied"))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # KEY=VALUE overrides written after the options (train, adapt) belong to the positional list
        if isinstance(getattr(args, "overrides", None), list) and all("=" in x and not x.startswith("-")
                                                                     for x in extra):
            args.overrides = [*args.overrides, *extra]
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except PseudoRGBDError as e:
        print(f"pseudo-rgbd {args.command}: error: {e}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as e:
        if (e.name or "").split(".")[0] != "torch":
            raise
        # torch is the `train` extra: training, adaptation and export need it, running and evaluating do not
        print(f"pseudo-rgbd {args.command}: error: this needs PyTorch, which is not installed: "
              f"pip install 'pseudo-rgbd[{TORCH_EXTRA}]' (tools/setup.sh installs it)", file=sys.stderr)
        return 1
    except (FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError) as e:
        # a path given on the command line that is of the wrong kind (an --out that is a file, a file that
        # is a folder): name it instead of a traceback
        what = next(text for kind, text in _PATH_ERRORS if isinstance(e, kind))
        where = e.filename if e.filename is not None else e
        print(f"pseudo-rgbd {args.command}: error: {where}: {what}", file=sys.stderr)
        return 1
    except OSError as e:  # e.g. the disk is full while writing outputs: what was written before stays valid
        where = f"{e.filename}: " if e.filename is not None else ""
        print(f"pseudo-rgbd {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"pseudo-rgbd {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
