"""Studies built on the closed loop: the paper's Tables II and III, compute-time benchmarks,
the same scenario on several plants side by side. May import anything in ``mjdmpc``."""
