"""Command-line entry point: ``gyrod [daemon options]`` or ``gyrod COMMAND ...``.

Each command lives in ``gyrod.commands.<name>`` and exposes
``build_parser() -> argparse.ArgumentParser`` and ``run(args) -> int``.  Without a
command name, gyrod runs the daemon (``gyrod.commands.run``).  This is the one place
that turns :class:`~gyrod.errors.GyrodError` into a one-line message and exit code.
"""

from __future__ import annotations

import importlib
import sys

from gyrod.console import err
from gyrod.errors import GyrodError

COMMANDS = {
    "analyze": "Allan deviation and the five IEEE Std 952 noise terms of a log",
    "compare": "the paper's Tables 1, 3, 4 on a log, plus each method's gain and lag",
    "simulate": "write an ADXRS300-like static log (the embedded default input)",
    "evaluate": "score every method on truth overlays of real gyro noise",
    "emulate": "play a log as a sampler board on a pty, or as a flight controller over MAVLink",
    "bench": "benchmarks: filter step against filterpy, identification, end to end",
}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    name = args[0] if args and args[0] in COMMANDS else "run"
    rest = args[1:] if name != "run" else args
    module = importlib.import_module(f"gyrod.commands.{name}")
    parser = module.build_parser()
    ns = parser.parse_args(rest)
    try:
        return int(module.run(ns))
    except GyrodError as e:
        err(f"gyrod: error: {e}")
        return e.exit_code
    except KeyboardInterrupt:
        err("gyrod: interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())
