"""Run records: the evidence behind a report, as files that travel with it.

A bundle is a folder of Apache Parquet tables that pandas, polars and DuckDB read directly
(``pd.read_parquet("records/episodes.parquet")``), the spec as recorded, and a manifest:

    runs.parquet      one row per run: identity, resolved config (canonical JSON), code identity,
                      parameter count, attempts, seconds, host, every tag
    metrics.parquet   every logged metric point (run_id, key, step, value, timestamp)
    episodes.parquet  every evaluation's per-episode outcomes
    plan.parquet      the runs the spec planned when the bundle was written (the report's scope)
    spec.yaml         the merged, validated spec as recorded
    manifest.json     format version, the study's presentation, and each file's sha256 and rows
    checkpoints/      with ``--checkpoints`` only: each finished run's final checkpoint

``schema`` names the tables and their types, ``write`` writes a bundle from any reader (the
MLflow store, or another bundle), ``read`` checks one and reads it as a
:class:`ablate.tracking.reader.StudyReader`, ``load`` imports one into a tracking store.
"""
