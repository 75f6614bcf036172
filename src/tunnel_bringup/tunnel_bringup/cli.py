"""``tunnelnav``: the one CLI. Each sub-command is a module (``tunnel_bringup.commands.<name>``;
``bench`` is ``tunnel_bench.command``, the benchmarks package above this one, found by name so that
the runtime packages never import it) providing ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``.

Bad input (unreadable files, impossible parameters, wrong usage) prints one line on stderr and
exits with status 2, never a traceback.

Building the parser imports every command module, so a command module imports its heavy
libraries (the simulator, numba's kernels) inside ``run``, and reads option choices from them
through :class:`LazyChoices`: ``tunnelnav demo`` starts talking within a second.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

from tunnel_common.allocator import keep_large_blocks_in_the_heap
from tunnel_common.errors import InputError

#: Sub-commands and their modules, in the order ``tunnelnav --help`` lists them.
COMMANDS = {name: f"tunnel_bringup.commands.{name}"
            for name in ("demo", "sim", "campaign", "perceive", "replay", "fly")} | {"bench": "tunnel_bench.command"}


class LazyChoices:
    """argparse ``choices`` read from ``module.attribute`` (names: its keys or items) when first
    needed: when that option is parsed or its help printed, not when the parser is built. Give the
    option a ``metavar`` (argparse formats the choices of an option without one when it is added).
    ``before_import`` runs before the module is first imported (a progress line: it may take seconds)."""

    def __init__(self, module: str, attribute: str, before_import: Callable[[], None] | None = None):
        self.module, self.attribute, self.before_import = module, attribute, before_import

    def _names(self) -> list[str]:
        if self.before_import is not None and self.module not in sys.modules:
            self.before_import()
        return sorted(getattr(importlib.import_module(self.module), self.attribute))

    def __contains__(self, name: object) -> bool:
        return name in self._names()

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def repo_root() -> Path:
    """The workspace root (TUNNELNAV_ROOT, set by ./tunnelnav; else the current directory)."""
    return Path(os.environ.get("TUNNELNAV_ROOT", ".")).resolve()


def _available_commands() -> dict[str, object]:
    mods = {}
    for name, module in COMMANDS.items():
        try:
            mods[name] = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name not in (module, module.split(".")[0]):  # not installed (e.g. no tunnel_bench)
                raise
    return mods


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    mods = _available_commands()
    parser = OneLineParser(prog="tunnelnav", description="TunnelNav: fly a quadrotor through unknown tunnels "
                           "(Elmokadem & Savkin, Robotica 2022).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    for name, mod in mods.items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
    return parser, mods


def main(argv: list[str] | None = None) -> int:
    parser, mods = build_parser()
    args = parser.parse_args(argv)
    keep_large_blocks_in_the_heap()  # replay, bench and the orchestrator move clouds too
    if not args.command:
        parser.print_help()
        return 2
    try:
        return int(mods[args.command].run(args) or 0)
    except InputError as exc:
        print(f"tunnelnav {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tunnelnav {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `tunnelnav sim --list-params | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
