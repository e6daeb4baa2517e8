"""The ``sketch2colab`` / ``s2c`` command line (DESIGN.md, "CLI contract").

Each stage module in this package exposes ``register(subparsers)``, which adds its
sub-command and sets ``func`` to a callable taking the parsed arguments and returning an
exit status. User errors (:class:`S2CError`), bad options included, print one line and exit 2.

Start-up stays fast (``benchmarks/cli_startup.py``): this module and the ``cmd_*`` modules
import only what building the parser needs; torch, trimesh, scipy and pyarrow are imported
by the command that uses them (``tests/pipelines/test_cli_basics.py`` checks it). That is
also why :func:`main` can still choose how torch's OpenMP threads wait: passively, unless the
user set ``OMP_WAIT_POLICY`` (``pipelines/cpu_share.py`` says why).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from sketch2colab.datasets.errors import ConfigError, S2CError
from sketch2colab.pipelines.cpu_share import sleep_idle_omp_threads
from sketch2colab.pipelines import (cmd_synth, cmd_ingest, cmd_storyboard, cmd_render, cmd_info, cmd_train,
                                    cmd_sample, cmd_evaluate, cmd_experiment, cmd_demo)

# The sub-command modules, in the order `s2c --help` lists them.
COMMAND_MODULES = (cmd_synth, cmd_ingest, cmd_storyboard, cmd_render, cmd_info, cmd_train, cmd_sample,
                   cmd_evaluate, cmd_experiment, cmd_demo)


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are :class:`ConfigError` (one line, exit 2 in
    :func:`main`) instead of argparse's usage block; sub-command parsers inherit the class."""

    def error(self, message: str) -> None:
        raise ConfigError(f"{self.prog}: {message}; see {self.prog} --help")


class VersionAction(argparse.Action):
    """``--version``: print ``s2c <installed version>``, reading the version only when asked
    (its module imports pyarrow, which ``--help`` does not need)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str = "show the version and exit") -> None:
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        from sketch2colab.datasets.shard_folder import code_version

        print(f"{parser.prog} {code_version()}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrorParser(
        prog="s2c",
        description="Sketch2Colab toolkit: motion data -> storyboard conditions -> training.",
    )
    parser.add_argument("--version", action=VersionAction)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in COMMAND_MODULES:
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    sleep_idle_omp_threads()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except S2CError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; re-run the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
