"""Recording: the recorder, the flight record (MCAP), flight-quality metrics, reports and figures."""
