"""Readers of single-scan point files: one module per format, each returning a :class:`ScanPoints`.

``read_scan_file(path, fields=...)`` picks the reader by file name (``formats.format_of``).
"""

from pipeline.scanfiles.formats import SCAN_SUFFIXES, ScanPoints, format_of, read_scan_file

__all__ = ["SCAN_SUFFIXES", "ScanPoints", "format_of", "read_scan_file"]
