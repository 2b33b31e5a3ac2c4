"""The ``ssao-torch`` command: one subcommand per module.

Each module named in :data:`COMMANDS` provides ``add_arguments(parser)`` and
``main(args) -> int`` (the exit status) and keeps its heavy imports inside ``main``. Only
the module of the command given is imported, so a command whose dependencies are missing
or broken cannot break the others (nor ``ssao-torch --help``).

The console script is :func:`launch`, which runs :func:`main` under
``OMP_WAIT_POLICY=PASSIVE`` unless the user set a policy (:mod:`ssao_torch.cli.threads`
says why and how); :func:`main` itself runs in the caller's process as it is.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

__all__ = ["COMMANDS", "main", "launch"]

#: subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("ssao_torch.cli.demo", "AO of every method on a built-in scene, written to a PNG figure"),
    "run": ("ssao_torch.batch.run", "AO of depth-map files, folders or globs, one output file per input"),
    "render": ("ssao_torch.truth.render", "depth maps (and reference AO) of a mesh from camera poses or an orbit"),
    "eval": ("ssao_torch.evaluation.harness", "every method on the built-in (or held-out) scenes against the references: docs/ACCURACY.md"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full arguments of ``command`` only (its module imported).

    Args:
        command: a key of :data:`COMMANDS`, or None (every command listed, none imported).
    """
    parser = argparse.ArgumentParser(prog="ssao-torch", description="Differentiable screen-space ambient occlusion.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        sub_parser = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            mod = importlib.import_module(module)
            mod.add_arguments(sub_parser)
            sub_parser.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = argv[0] if argv and argv[0] in COMMANDS else None
    args = build_parser(command).parse_args(argv)
    return int(args._module.main(args) or 0)


def launch() -> None:
    """The ``ssao-torch`` console script: :func:`main` with the wait policy in the environment.

    Importing this package has loaded torch, whose OpenMP runtime read ``OMP_WAIT_POLICY``
    when it loaded; where the user set none, this process is replaced once (``os.execve``,
    same interpreter and command line) by one whose environment has ``PASSIVE``. The
    restart costs one more interpreter start and torch import; a user who sets the
    variable (any value) skips it.
    """
    from .threads import relaunch_env

    env = relaunch_env(os.environ, torch_loaded="torch" in sys.modules)
    if env is not None:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *sys.orig_argv[1:]], env)
    sys.exit(main())


if __name__ == "__main__":
    launch()
