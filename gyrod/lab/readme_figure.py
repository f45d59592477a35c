"""The README's picture: raw rate, start-up bias removal (``none``) and the default ``ms-rate``
on a real moving segment, the PX4 ULog of the shared data (a board moving for ~5 s,
then still for ~60 s; 250 Hz, already calibrated and low-passed on board).

Both methods are built from one still window, the log's last ``ID_S`` seconds (deg/s in
the plot, rad/s into the methods), and then filter the whole log from its first sample, as a
daemon started from a saved state (``--state-file``) does; the plotted part (the first
``SHOWN_S`` seconds) does not overlap the window.  Three rows, one axis (``--axis``, default
the one that moves most): the rate over the motion and the rest (deg/s), the rest magnified
(deg/s), and the integrated angle (deg), where a bias left in the output shows as drift.

    python -m gyrod.lab.readme_figure -o docs/moving-segment.png

Exit 2 with one line when the log is absent or unreadable.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.estimators.methods import make_method
from gyrod.lab.evaluate import shared_data_dir
from gyrod.samples import AXES, DEG_PER_RAD, RAD_PER_DEG

DEFAULT_LOG = "px4_ulog/sample.ulg"
ID_S = 30.0  #: the still window both methods are built from: the log's last ID_S seconds
SHOWN_S = 20.0  #: the plotted part: the log's first SHOWN_S seconds
REST_FROM_S = 6.5  #: the magnified rest starts here (the motion has ended by then)
FloatArray = npt.NDArray[np.float64]


def run_methods(z_dps: FloatArray, rate_hz: float, axis: int) -> dict[str, FloatArray]:
    """Raw, ``none`` and ``ms-rate`` outputs (deg/s) of one axis of ``z_dps`` (n, 3), both
    methods built from the last ``ID_S`` seconds.  ValueError when the log is shorter than
    ``ID_S + SHOWN_S``."""
    n = z_dps.shape[0]
    n_id = int(round(ID_S * rate_hz))
    if n < n_id + int(round(SHOWN_S * rate_hz)):
        raise ValueError(f"the log has {n / rate_hz:.1f} s; the figure needs {ID_S + SHOWN_S:g} s")
    z = z_dps[:, axis] * RAD_PER_DEG
    usable = np.isfinite(z)
    out = {"raw": z_dps[:, axis].copy()}
    for name in ("none", "ms-rate"):
        m = make_method(name, z[n - n_id:], rate_hz)
        out[name] = m.process(z, usable).rate_rad_s * DEG_PER_RAD
    return out


def plot(outputs: dict[str, FloatArray], rate_hz: float, axis: str, source: str, path: Path) -> None:
    """The three-row figure of :func:`run_methods`' outputs, written as a PNG to ``path``."""
    import matplotlib  # noqa: PLC0415 (desk only)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    n = int(round(SHOWN_S * rate_hz))
    t = np.arange(n) / rate_hz
    style = {"raw": ("raw", "0.55", 1.6), "none": ("start-up bias removal (none)", "tab:blue", 1.1),
             "ms-rate": ("gyrod ms-rate (default)", "tab:red", 1.3)}
    fig, axs = plt.subplots(3, 1, figsize=(10, 7.4), sharex=True, gridspec_kw={"height_ratios": [3, 2, 2]})
    rest = t >= REST_FROM_S
    for name, y in outputs.items():
        label, colour, width = style[name]
        y = y[:n]
        axs[0].plot(t, y, color=colour, lw=width, label=label)
        axs[1].plot(t[rest], y[rest], color=colour, lw=width, label=label)
        axs[2].plot(t, np.cumsum(np.nan_to_num(y)) / rate_hz, color=colour, lw=width, label=label)
    axs[0].set_ylabel(f"{axis} rate (deg/s)")
    axs[0].set_title(f"{Path(source).name}: a PX4 board (AUAV-X2.1) moving, then still ({rate_hz:g} Hz, axis {axis})",
                     fontsize=11)
    axs[0].legend(loc="upper right", fontsize=10)
    axs[1].set_ylabel("at rest (deg/s)")
    axs[1].set_ylim(-0.3, 0.3)
    axs[1].axhline(0.0, color="k", lw=0.5)
    axs[1].text(0.01, 0.92, "ms-rate: in motion until the bout's memory fades, then exactly 0 (its rest decision); "
                "bias removal: the noise; raw: noise and bias",
                transform=axs[1].transAxes, fontsize=9, va="top")
    axs[2].set_ylabel("integrated angle (deg)")
    axs[2].set_xlabel("time (s)")
    axs[2].text(0.99, 0.92, "the same turn in all three; the raw bias drifts", transform=axs[2].transAxes,
                fontsize=9, va="top", ha="right")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.tick_params(labelsize=9)
    fig.text(0.01, 0.005, f"both methods built from the log's last {ID_S:g} s (still), then run from its first "
             "sample; python -m gyrod.lab.readme_figure", fontsize=8, color="0.35")
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m gyrod.lab.readme_figure", description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", type=Path, default=None, help=f"a moving-then-still log (default: {DEFAULT_LOG} "
                    "of the shared data)")
    ap.add_argument("--axis", choices=AXES, default=None, help="the axis shown (default: the one that moves most)")
    ap.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    args = ap.parse_args(argv)
    from gyrod.replay import load_noise_dps  # noqa: PLC0415

    log = args.log or shared_data_dir() / DEFAULT_LOG
    try:
        if not Path(log).is_file():
            raise InputError(str(log), "log not found: pass --log LOG or set GYROD_SHARED_DATA")
        z_dps, rate_hz, source = load_noise_dps(log)
        n_shown = int(round(SHOWN_S * rate_hz))
        axis = AXES.index(args.axis) if args.axis else int(np.nanargmax(np.nanstd(z_dps[:n_shown], axis=0)))
        outputs = run_methods(z_dps, rate_hz, axis)
    except (InputError, ValueError) as e:
        sys.stderr.write(f"readme_figure: {e}\n")
        return 2
    plot(outputs, rate_hz, AXES[axis], source, args.output)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
