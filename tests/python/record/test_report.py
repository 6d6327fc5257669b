"""The report's figures from a flight record's raw events."""

from __future__ import annotations


def test_requests_in_flight_over_time_counts_the_overlap():
    """The timeline's top panel: launched and not yet ready, whatever the outcome; a request
    without a result counts to the end of the flight."""
    from diffwam_exec.record.report import requests_in_flight_over_time

    requests = [{"t_launch_s": 0.0, "t_ready_s": 3.0}, {"t_launch_s": 1.0, "t_ready_s": 4.0},
                {"t_launch_s": 3.0, "t_ready_s": None}]
    times, counts = requests_in_flight_over_time(requests, t_end_s=10.0)
    assert list(zip(times, counts)) == [(0.0, 1), (1.0, 2), (3.0, 1), (3.0, 2), (4.0, 1), (10.0, 0)]
