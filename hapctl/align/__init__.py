"""Time alignment: every BioTac sample gets the carriage position at the time it was taken.

- `estimate_clocks(commands, status, tags, tactile) -> ClockEstimates`: camera latency and status
  lag (cross-correlation against the commanded motion), BioTac clock offset and drift (robust
  lower-envelope fit); stored with the run (`to_dict`).
- `Aligner(config, clocks)`: online Kalman fusion (filterpy) with a state buffer and replay for
  late records; `add(commands=..., status=..., tags=...)`, `position_at(t) -> (mean, cov)`.
- `smooth(commands, status, tags, config, clocks) -> Track`: offline RTS smoother over an episode,
  same `position_at`.
- `make_windows(frames, estimator, clocks, normalise, config) -> Samples`: training samples
  (57 normalised values + position) with flags.
- `kinsim.simulate`: a kinematic simulation of the same streams, with ground truth.

See docs/alignment.md.
"""

from hapctl.align.clocks import ClockEstimates, estimate_clocks
from hapctl.align.config import AlignConfig
from hapctl.align.kalman import Aligner, Track, smooth
from hapctl.align.windows import (
    ALL_FLAGS,
    COVARIANCE,
    CRC,
    EXTRAPOLATED,
    FLAG_NAMES,
    GAP,
    GLITCH,
    Samples,
    make_windows,
    range_normaliser,
)

__all__ = [
    "ALL_FLAGS",
    "COVARIANCE",
    "CRC",
    "EXTRAPOLATED",
    "FLAG_NAMES",
    "GAP",
    "GLITCH",
    "AlignConfig",
    "Aligner",
    "ClockEstimates",
    "Samples",
    "Track",
    "estimate_clocks",
    "make_windows",
    "range_normaliser",
    "smooth",
]
