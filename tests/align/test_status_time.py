"""Status reports timed by the query that asked for them (`AlignConfig.status_time = "query"`):
a starved host's reading delays do not move them; without query times nothing changes."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import numpy as np
import pytest

from hapctl.align import AlignConfig, ClockEstimates, estimate_clocks, kinsim
from hapctl.align.clocks import fit_status_clock, refit_status_clock
from hapctl.align.kalman import STATUS, sensor_measurements
from hapctl.align.streams import merge_status, status_columns, tag_columns
from hapctl.errors import DataError
from tests.align.labels import fused_label_rms

LEAD = 0.001  # the `?` leaves the host 1 ms before the controller samples


def _status_timing(ep: kinsim.Episode, ck: ClockEstimates, config: AlignConfig) -> np.ndarray:
    """Error of the reports' effective times (as the filter uses them) against their samples."""
    st = status_columns(ep.status)
    meas = sensor_measurements(st, tag_columns(()), ck, config)
    sample = st.t_query_s + LEAD
    return np.sort(meas.t[meas.kind == STATUS]) - np.sort(sample)


def test_query_times_undo_a_starved_hosts_reading_delays() -> None:
    """A fifth of the reports reach the host up to 0.1 s late (its reader starved; a late report
    holds up those behind it). Timed by their arrivals, the reports are tens of milliseconds off
    and the labels fused from them and the camera's tags far from the truth; timed by their
    queries, they are within the lag's own jitter and the labels as good as on an idle host."""

    def run(stall: float, status_time: str) -> tuple[float, float, ClockEstimates]:
        p = kinsim.KinSimParams(duration_s=30.0, status_query_lead_s=LEAD, status_stall_prob=stall,
                                camera_clock_offset_s=1815.4)
        ep = kinsim.simulate(p, seed=1)
        cfg = AlignConfig(status_time=status_time, use_commands=False)  # type: ignore[arg-type]
        label_rms, ck = fused_label_rms(ep, cfg)
        err = _status_timing(ep, ck, cfg)
        return float(np.sqrt(np.mean((err - np.median(err)) ** 2))), label_rms, ck

    idle_t, idle_mm, ck_idle = run(0.0, "query")
    arr_t, arr_mm, ck_arr = run(0.2, "arrival")
    q_t, q_mm, ck_q = run(0.2, "query")
    # the round trip: the lag (40 ms) plus the query's lead, and how late the host read
    assert ck_idle.status_rtt_s == pytest.approx(0.041, abs=0.002)
    assert ck_q.status_rtt_s == pytest.approx(0.041, abs=0.004)
    assert ck_idle.status_late_p95_s < 0.005 < 0.03 < ck_q.status_late_p95_s
    assert ck_arr.status_queried == 0 and math.isnan(ck_arr.status_rtt_s)
    assert ck_q.status_queried == len(status_columns(kinsim.simulate(
        kinsim.KinSimParams(duration_s=30.0, status_query_lead_s=LEAD), seed=1).status))
    assert q_t < 0.003 and idle_t < 0.003  # the lag's jitter is 2 ms
    assert arr_t > 0.01
    assert q_mm < 1.1 * idle_mm, (q_mm, idle_mm)
    assert arr_mm > 5.0 * q_mm, (arr_mm, q_mm)


def test_reports_without_query_times_keep_their_arrivals(episode: kinsim.Episode) -> None:
    """The simulator's reports carry no query: no round trip, and the reports timed by their
    arrival as before (no warning: lockstep polling delays nothing); with `status_time =
    "arrival"` a measured round trip is unused."""
    ck = estimate_clocks(episode.commands, episode.status, episode.tags, episode.tactile)
    assert math.isnan(ck.status_rtt_s) and ck.status_queried == 0
    assert not any("round trip" in w for w in ck.warnings)
    st = status_columns(episode.status)
    assert np.isnan(st.t_query_s).all()
    np.testing.assert_array_equal(ck.status_arrivals(st), st.t_host_s)
    p = kinsim.KinSimParams(duration_s=10.0, status_query_lead_s=LEAD, status_stall_prob=0.3)
    ep = kinsim.simulate(p, seed=4)
    ck = estimate_clocks(ep.commands, ep.status, ep.tags, ep.tactile)
    assert math.isfinite(ck.status_rtt_s)
    st = status_columns(ep.status)
    meas = sensor_measurements(st, tag_columns(()), ck, AlignConfig(status_time="arrival"))
    np.testing.assert_allclose(np.sort(meas.t[meas.kind == STATUS]), st.t_host_s - ck.status_lag_s)
    # a report the driver could not pair keeps its arrival, the others their query plus the trip
    half = [replace(r, t_query_s=math.nan) if i % 2 else r for i, r in enumerate(ep.status)]
    sh = status_columns(half)
    t = ck.status_arrivals(sh)
    odd = np.isnan(sh.t_query_s)
    np.testing.assert_array_equal(t[odd], sh.t_host_s[odd])
    np.testing.assert_allclose(t[~odd], sh.t_query_s[~odd] + ck.status_rtt_s)


def test_the_round_trip_needs_ten_paired_reports_and_refits_leave_the_rest() -> None:
    ep = kinsim.simulate(kinsim.KinSimParams(duration_s=10.0, status_query_lead_s=LEAD), seed=5)
    fields, why = fit_status_clock(ep.status[:9])
    assert fields == {} and why is not None and "only 9 reports" in why
    base = ClockEstimates.nominal()
    ck = refit_status_clock(base, ep.status)
    assert ck.status_queried == len(ep.status) and ck.camera_latency_s == base.camera_latency_s
    rtt = np.array([r.t_host_s - r.t_query_s for r in ep.status])
    assert ck.status_rtt_s == pytest.approx(float(np.median(rtt)), abs=1e-12)
    # only the last span_s: reports before a cut, with another round trip, are not mixed in
    t_cut = ep.status[len(ep.status) // 2].t_host_s
    slow = [replace(r, t_query_s=r.t_query_s - 0.5) for r in ep.status if r.t_host_s < t_cut]
    fresh = [r for r in ep.status if r.t_host_s >= t_cut]
    ck2 = refit_status_clock(base, slow + fresh, span_s=fresh[-1].t_host_s - t_cut)
    assert ck2.status_queried == len(fresh) and ck2.status_rtt_s < 0.05
    assert refit_status_clock(base, ep.status, AlignConfig(status_time="arrival")) is base
    assert refit_status_clock(base, [replace(r, t_query_s=math.nan) for r in ep.status]) is base
    assert refit_status_clock(base, []) is base
    assert ClockEstimates.from_dict(ck.to_dict()) == ck


def test_status_columns_read_merge_and_refuse_a_query_after_its_report() -> None:
    ep = kinsim.simulate(kinsim.KinSimParams(duration_s=5.0, status_query_lead_s=LEAD), seed=6)
    a, b = status_columns(ep.status[:40]), status_columns(ep.status[30:])
    m = merge_status(a, b)
    full = status_columns(ep.status)
    np.testing.assert_array_equal(m.t_query_s, full.t_query_s)
    assert m.duplicates == 10
    bad = [*ep.status[:3], replace(ep.status[3], t_query_s=ep.status[3].t_host_s + 0.01)]
    with pytest.raises(DataError, match=r"status record 3: t_query_s .* after its arrival"):
        status_columns(bad)

    class Old:  # a record written before reports carried their query
        t_host_s, x_mm, y_mm = 1.0, 2.0, 3.0

    assert np.isnan(status_columns([Old()]).t_query_s).all()


def test_bad_status_time_is_named() -> None:
    from hapctl.config import from_mapping
    from hapctl.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape("align.status_time: 'sent' is not one of 'query', 'arrival'")):
        from_mapping(AlignConfig, {"status_time": "sent"}, "align")
