"""Where a fleet keeps its own files inside the output root: ``OUT/_harpnext/``.

One name for each, so the writers (manifest, report) and the readers (``harpnext report`` of a
fleet folder, the discovery that never treats them as logs) agree. Keys are ``/``-separated and
relative to the output root (a local folder or an object-store prefix).
"""

from __future__ import annotations

PREFIX = "_harpnext"  # the folder: never searched for logs, never labelled
RECORDS = f"{PREFIX}/records"  # one JSON record per ended input, until compacted
MANIFEST = f"{PREFIX}/manifest.parquet"  # every record, compacted at the end of a run
REPORT = f"{PREFIX}/report.json"  # the run's report (``pipeline.fleet.report``)
