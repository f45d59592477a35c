"""Cost of ``ms-rate`` per sample and axis in its regimes, next to the paper's ``ms-fakf``
measured in the same run (``gyrod bench``): at rest, in motion (the band model), in motion
with a tracked vibration line (phasor filters plus the FFT line search every half window),
and with the 0.1 s pass-through of broadband vibration.

Synthetic, seeded input at 100 Hz, 0.35 deg/s white noise: the cost depends on the regime,
not on the noise.  Best of five runs of a whole block (the daemon's replay path; a live
daemon at 1 kHz calls with a few samples and pays the call overhead on top)."""

from __future__ import annotations

import numpy as np

from gyrod.lab.timing import best_time_s

FS = 100.0
D2R = np.pi / 180.0



def bench_ratekf(n: int = 100_000) -> dict[str, float]:
    """us per sample and axis of ms-rate in each regime, and of ms-fakf (the reference)."""
    from gyrod.estimators.methods import make_method
    from gyrod.estimators.ratekf import make_rate_filter

    rng = np.random.default_rng(2026)
    still = 0.35 * rng.standard_normal(6000) * D2R
    noise = 0.35 * rng.standard_normal(n)
    t = np.arange(n) / FS
    sos_free = 15.0 * np.sin(2 * np.pi * 0.7 * t) + 6.0 * np.sin(2 * np.pi * 1.9 * t + 1.0)
    cases = {
        "rest": noise,
        "motion": noise + sos_free,
        "motion_line": noise + sos_free + np.sin(2 * np.pi * 13.0 * t),
        "broadband": noise + np.convolve(rng.standard_normal(n), [1.0, -1.0], mode="same") * 2.0,
    }
    ok = np.ones(n, np.bool_)
    res: dict[str, float] = {}
    for name, z_dps in cases.items():
        z = z_dps * D2R

        def run(z: np.ndarray = z) -> None:
            make_rate_filter(still, FS).process(z, ok)

        run()  # compile / load the cache
        build = best_time_s(lambda: make_rate_filter(still, FS))
        res[f"ms_rate_{name}_us"] = max(best_time_s(run) - build, 0.0) / n * 1e6
    ref = make_method("ms-fakf", still, FS)
    ref.process(still[:10], ok[:10])
    z = noise * D2R
    res["ms_fakf_us"] = best_time_s(lambda: ref.process(z, ok)) / n * 1e6
    res["ratio_motion_line_to_ms_fakf"] = res["ms_rate_motion_line_us"] / res["ms_fakf_us"]
    return res
