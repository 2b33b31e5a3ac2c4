"""The ``ssao-torch`` command: one subcommand per module.

Each module named in :data:`COMMANDS` provides ``add_arguments(parser)`` and
``main(args) -> int`` (the exit status) and keeps its heavy imports inside ``main``. Only
the module of the command given is imported, so a command whose dependencies are missing
or broken cannot break the others (nor ``ssao-torch --help``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

__all__ = ["COMMANDS", "main"]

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


if __name__ == "__main__":
    sys.exit(main())
