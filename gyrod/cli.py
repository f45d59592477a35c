"""Command-line entry point: ``gyrod [daemon options]`` or ``gyrod COMMAND ...``.

Each command lives in ``gyrod.commands.<name>`` and exposes
``build_parser() -> argparse.ArgumentParser`` and ``run(args) -> int``.  Without a
command name, gyrod runs the daemon (``gyrod.commands.run``).  This is the one place
that turns :class:`~gyrod.errors.GyrodError` into a one-line message and exit code, and a
missing optional package (:mod:`gyrod.extras`) into the extra that installs it (exit 2).
"""

from __future__ import annotations

import importlib
import sys

from gyrod.commands import COMMANDS
from gyrod.console import err
from gyrod.errors import EXIT_INPUT, GyrodError
from gyrod.extras import missing_extra, needs_message


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    name = args[0] if args and args[0] in COMMANDS else "run"
    rest = args[1:] if name != "run" else args
    what = "gyrod" if name == "run" else f"gyrod {name}"
    try:
        module = importlib.import_module(f"gyrod.commands.{name}")
        parser = module.build_parser()
        ns = parser.parse_args(rest)
        return int(module.run(ns))
    except GyrodError as e:
        err(f"gyrod: error: {e}")
        return e.exit_code
    except ModuleNotFoundError as e:  # an optional package (gyrod.extras) that this install leaves out
        if missing_extra(e.name) is None:
            raise
        err(f"gyrod: error: {needs_message(str(e.name), what)}")
        return EXIT_INPUT
    except KeyboardInterrupt:
        err("gyrod: interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
