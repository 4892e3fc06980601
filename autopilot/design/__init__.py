"""Offline design from the plant: trim, linearisation, the gain schedule and performance (range,
endurance, propeller choice).  Used at start-up and by the analysis tools; no I/O at flight time."""
