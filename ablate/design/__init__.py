"""The design of a study before it trains: what it can resolve and what it costs.

Pure arithmetic (power.py: the Δ half-width and minimum detectable effect of a design; cost.py:
wall and CPU time from per-run seconds; throughput.py: a study's workload and the seconds per
step it is priced at) apart from what reads this machine: calibrate.py times real training
steps and environment steps, clipping.py reads the benchmark's episode lengths. Measured
throughput of finished runs comes from the tracking store (ablate.tracking.timings) and the
design section in a work directory is assembled by ablate.report.design; neither lives here, so
nothing in this package reads MLflow.
"""
