"""The ``leapbot`` command line.

Each command is a module, imported only when it runs, with ``add_arguments(parser)`` and
``run(args) -> int``. ``--json`` ends with one JSON line on stdout. A user error is one line on
stderr, ``leapbot COMMAND: error: ...``, exit code 2 (``LEAPBOT_DEBUG=1``: raised instead).
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

from leapbot_lite.config import ConfigError

# command name -> (module, one-line help). Add a line here for a new command.
COMMANDS: dict[str, tuple[str, str]] = {
    "demos": ("leapbot_lite.data.cli_demos", "generate expert demonstrations"),
    "expert": ("leapbot_lite.sim.cli_expert", "evaluate the scripted expert"),
    "bench": ("leapbot_lite.bench", "run a benchmark (render, jepa, inference, viewer, ...)"),
    "train": ("leapbot_lite.engine.cli_train", "train a pipeline stage"),
    "view": ("leapbot_lite.viewer.cli_view", "view episodes in 3D with viser"),
    "play": ("leapbot_lite.viewer.cli_play", "play the world and a policy live in viser"),
    "eval": ("leapbot_lite.evaluation.cli_eval", "closed-loop evaluation of a policy"),
    "reproduce": ("leapbot_lite.evaluation.cli_reproduce", "run the whole pipeline"),
    "export-pretrained": ("leapbot_lite.pretrained", "write a policy's weights as a bundle"),
}


def _usage() -> str:
    lines = ["usage: leapbot COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<18} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run 'leapbot COMMAND --help' for a command's options."]
    return "\n".join(lines)


DEBUG_ENV = "LEAPBOT_DEBUG"  # =1: user errors are raised with their traceback


def one_line(text: str) -> str:
    """``text`` with its lines joined by ``"; "`` (an error is one line on stderr)."""
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``PROG: error: MESSAGE`` (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {one_line(message)}\n")


def user_error(e: BaseException) -> str | None:
    """The one-line message of an error a user's input caused (a ``ConfigError``, an OS error,
    bad JSON or UTF-8, an ``ArgumentTypeError``), or None (a bug keeps its traceback)."""
    if isinstance(e, (ConfigError, argparse.ArgumentTypeError)):
        return one_line(e)
    if isinstance(e, json.JSONDecodeError):
        return one_line(f"invalid JSON ({e})")
    if isinstance(e, UnicodeDecodeError):
        return one_line(f"a text file is not UTF-8 ({e.reason} at byte {e.start})")
    if isinstance(e, OSError):
        what = e.strerror or str(e) or type(e).__name__
        names = [str(n) for n in (e.filename, e.filename2) if n is not None]
        return one_line(f"{' -> '.join(names)}: {what}" if names else what)
    return None


def print_result(result: dict, as_json: bool) -> None:
    """A command's result: one JSON line (``--json``) or one ``key: value`` line per field."""
    if as_json:
        print(json.dumps(result))
        return
    width = max((len(str(k)) for k in result), default=0)
    for key, value in result.items():
        print(f"{key:>{width}}: {value}")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"leapbot: error: unknown command {name!r} (expected one of {', '.join(COMMANDS)}; "
              f"see 'leapbot --help')", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    parser = Parser(prog=f"leapbot {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        print(f"leapbot {name}: interrupted (run the same command again to resume)",
              file=sys.stderr)
        return 130
    except Exception as e:
        message = user_error(e)
        if message is None or os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            raise
        print(f"leapbot {name}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
