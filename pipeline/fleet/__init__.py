"""Fleet labelling: many logs in one command, on this machine (processes) or a Ray cluster, resumable.

discover (SOURCES -> logs), manifest (per-input records, manifest.parquet), job (one log in a
worker, failure kinds), local / ray_engine (the engines), storage (local folders and object
stores), report (report.json), run (the driver shared by both engines).
"""
