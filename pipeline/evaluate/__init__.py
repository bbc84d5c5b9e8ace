"""(prediction, truth) pairs for ``harpnext evaluate``.

From a log (``log``), a Parquet file (``parquet``) or scan files (``scans``).
"""
