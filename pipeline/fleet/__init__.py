"""Fleet labelling: many logs in one command, on this machine (processes) or a Ray cluster, resumable.

discover (SOURCES -> logs), layout (the files under ``OUT/_harpnext``), manifest (per-input records,
manifest.parquet), result (what labelling one log produced), job (one log in a worker, failure
kinds), local / ray_engine (the engines) and engines (choosing one), storage (local folders and
object stores), report (report.json), and the driver shared by both engines: run (``run_fleet``)
with options, resume (what a run skips), schedule (the queue), policy (retry, quarantine, fail),
ledger (records and progress as inputs end), progress and loop.
"""
