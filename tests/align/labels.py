"""The label error of a kinematic episode, as the alignment tests measure it."""

from __future__ import annotations

import numpy as np

from hapctl.align import AlignConfig, ClockEstimates, estimate_clocks, kinsim, smooth


def fused_label_rms(ep: kinsim.Episode, config: AlignConfig) -> tuple[float, ClockEstimates]:
    """Clocks estimated from the episode's streams, the positions fused from its status reports
    and tags at its BioTac frames (200 frames trimmed at each end), and their rms distance from
    the truth (mm), with the clocks."""
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile, config)
    t = ep.tactile_device_to_host(np.array([f.t_device_s for f in ep.tactile]))[200:-200]
    m, _ = smooth(None, ep.status, ep.tags, config, ck).position_at(t)
    return float(np.sqrt(np.mean(np.sum((m - ep.truth_at(t)) ** 2, axis=1)))), ck
