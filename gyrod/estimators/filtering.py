"""The contract every per-axis compensation method meets, and the diagnostics record.

A method is a per-axis object built from a still warm-up window.  The daemon, the
``compare`` / ``evaluate`` harnesses and the benchmarks all drive methods through
this interface only, so they can be swapped by name (``--method``).

Causality: ``process`` output at sample k depends only on inputs 0..k.
Units: rates in rad/s at this boundary, sensor time in integer microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
#: the one zero behind every "no line tracked" ``AxisOutput.vib_hz`` (read-only views of it)
_NO_LINE = np.zeros(1)
_NO_LINE.flags.writeable = False


@dataclass(frozen=True, slots=True)
class AxisOutput:
    """What a method reports for each input sample of a block (all arrays length n).

    ``rate_rad_s``       the compensated rate (NaN where the input was unusable and the
                         method could not predict one).
    ``bias_rad_s``       the bias (drift) the method removed at that sample.
    ``alpha``            the fuzzy weight on R (1.0 for methods without one).
    ``innovation_rad_s`` measurement minus prediction (NaN where not updated).
    ``innovation_var``   theoretical innovation variance, (rad/s)^2 (NaN where none).
    ``moving``           the method's rest / motion decision (False for methods without one;
                         meaningful only where the method's ``has_rest_decision`` is True).
    ``vib_hz``           frequency of the first-found vibration line the method tracks at that
                         sample, Hz (0 where none).  Optional in the constructor: ``None``
                         (the default) means "no line tracked" and becomes zeros: a
                         read-only view of one shared zero (no per-block allocation; a
                         reader that tried to write it gets a ValueError).
    """

    rate_rad_s: FloatArray
    bias_rad_s: FloatArray
    alpha: FloatArray
    innovation_rad_s: FloatArray
    innovation_var: FloatArray
    moving: BoolArray
    vib_hz: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.vib_hz is None:
            object.__setattr__(self, "vib_hz", np.broadcast_to(_NO_LINE, self.rate_rad_s.shape[:1]))

    @property
    def vib_hz_array(self) -> FloatArray:
        """``vib_hz`` typed as an array (never None after construction)."""
        assert self.vib_hz is not None
        return self.vib_hz

    @staticmethod
    def concat(parts: list[AxisOutput]) -> AxisOutput:
        return AxisOutput(*(np.concatenate([getattr(p, f) for p in parts]) for f in AxisOutput.__slots__))


class AxisMethod(Protocol):
    """One axis of a compensation method.  Build with a factory taking
    ``(still_window_rad_s, rate_hz, **settings)``."""

    name: str
    #: True when ``AxisOutput.moving`` is a real rest / motion decision (an output of
    #: exactly 0, or the tracked vibration line, where ``moving`` is False).  Methods
    #: without the attribute have none (read it with ``getattr(m, "has_rest_decision", False)``).
    has_rest_decision: bool
    # Optional, not part of the protocol's required members: ``tracks_vibration = False``
    # says ``AxisOutput.vib_hz`` is never non-zero (the method tracks no vibration line);
    # a method without the attribute may track lines (read ``getattr(m, "tracks_vibration", True)``).

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        """Filter a block of consecutive samples.  ``usable[k]`` False (NaN, saturated,
        rejected) means sample k must not enter the state: the method predicts across it.
        State carries over between calls, so any split of a record into blocks gives the
        same output."""
        ...

    def skip(self, n_missing: int) -> None:
        """Tell the method that ``n_missing`` samples were lost (a gap): it propagates
        its state across them without measurements."""
        ...

    def restart(self) -> None:
        """Forget the dynamic state (motion decision, rate estimate, filter covariance and
        memory) and keep the model and the bias: the next sample is filtered as the first
        one after a long gap, a clock restart or a load from a saved state."""
        ...

    def fit(self, still_window_rad_s: FloatArray) -> Any:
        """Identify a model from a new still window without touching the filter state
        (the daemon calls it on a worker thread)."""
        ...

    def swap(self, model: Any) -> None:
        """Put a model from :meth:`fit` in force, without a jump in the output (cheap:
        called between blocks on the sample path)."""
        ...

    def refit(self, still_window_rad_s: FloatArray) -> None:
        """``swap(fit(window))``."""
        ...

    def rebias(self, bias_rad_s: float) -> float:
        """The sensor was verified still over a stretch whose mean is ``bias_rad_s`` (rad/s):
        take it as the bias from now on (called after the :meth:`swap` of a model identified
        on a verified still stretch that replaces a saved state's: its bias may have moved
        since, across a power cycle).  Returns the change, rad/s."""
        ...

    def get_state(self) -> dict[str, Any]:
        """The whole filter state (model included) as JSON-able plain data."""
        ...

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state produced by ``get_state``; the output continues bit-exactly."""
        ...
