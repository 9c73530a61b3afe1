"""The report stage: the phase table, statistics and figures."""
