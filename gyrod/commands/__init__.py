"""Command modules: each has ``build_parser()`` and ``run(args) -> int``."""

from __future__ import annotations

COMMANDS = {
    "analyze": "Allan deviation and the five IEEE Std 952 noise terms of a log",
    "compare": "the paper's Tables 1, 3, 4 on a log, plus each method's gain and lag",
    "simulate": "write an ADXRS300-like static log (the embedded default input)",
    "evaluate": "score every method on truth overlays of real gyro noise",
    "emulate": "play a log as a sampler board on a pty, or as a flight controller over MAVLink",
    "bench": "benchmarks: filter step against filterpy, identification, end to end",
    "kernels": "compile the filter kernels ahead of time (the daemon then runs without numba)",
}
COMMAND_HELP = "\n".join(f"  {name:10s}{text}" for name, text in COMMANDS.items())
