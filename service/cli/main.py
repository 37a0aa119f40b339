"""The ``scancell`` command line: JSON on stdout for programs, human text on stderr.

Exit status: 0 success, 2 usage error, 3 a contract error (its JSON on stdout), 1 unexpected failure.
"""
from __future__ import annotations

import argparse
import os
import sys

from scancell.schemas.errors import PlanError
from scancell.service.cli.common import emit, say
from scancell.service.cli.local import add_local, add_paper, add_secure, add_warmup
from scancell.service.cli.planner import add_plan, add_stop
from scancell.service.cli.programs import add_console, add_foxglove, add_ros2, add_service


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scancell", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, help_: str, func) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(func=func)
        return p

    for extra in _commands():
        extra(add)
    return parser


def _commands():
    """Every group's registration of its subcommands."""
    return [add_local, add_paper, add_plan, add_stop, add_service, add_warmup, add_secure, add_foxglove, add_ros2,
            add_console]


def main(argv: list[str] | None = None) -> int:
    rc = _main(argv)
    if "ompl" in sys.modules:
        # OMPL's nanobind bindings report their module-level objects as leaks at interpreter exit;
        # the work is done and flushed, so leave without the teardown noise.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


def _main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PlanError as exc:
        emit(exc.to_dict())
        say(f"scancell {args.command}: {exc.code.value}: {exc.message}")
        return 3
    except KeyboardInterrupt:
        say("interrupted")
        return 130
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
