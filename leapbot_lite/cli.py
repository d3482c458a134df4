"""The ``leapbot`` command line.

Each command lives in its own module, imported only when that command runs (so ``leapbot
train`` never imports MuJoCo, and ``leapbot --help`` is instant). A command module exposes::

    def add_arguments(parser: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

Commands that take ``--json`` end with exactly one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# command name -> (module, one-line help). Add a line here for a new command.
COMMANDS: dict[str, tuple[str, str]] = {
    "demos": ("leapbot_lite.data.cli_demos", "generate expert demonstrations"),
    "expert": ("leapbot_lite.sim.cli_expert", "evaluate the scripted expert"),
    "bench": ("leapbot_lite.bench", "run a benchmark (render, jepa, inference, viewer, ...)"),
    "train": ("leapbot_lite.engine.cli_train", "train a pipeline stage"),
    "view": ("leapbot_lite.viewer.cli_view", "view episodes in 3D with viser"),
    "eval": ("leapbot_lite.evaluation.cli_eval", "closed-loop evaluation of a policy"),
    "reproduce": ("leapbot_lite.evaluation.cli_reproduce", "run the whole pipeline"),
}


def _usage() -> str:
    lines = ["usage: leapbot COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<10} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run 'leapbot COMMAND --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"leapbot: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"leapbot {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    from leapbot_lite.config import ConfigError

    try:
        return int(module.run(args) or 0)
    except ConfigError as e:
        print(f"leapbot {name}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
