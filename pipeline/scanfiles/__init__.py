"""Readers of single-scan point files: one module per format, each returning a :class:`ScanPoints`.

``read_scan_file(path, fields=...)`` (``factory``) picks the reader by file name
(``base.format_of``); ``base`` holds what the readers share.
"""

from pipeline.scanfiles.base import SCAN_SUFFIXES, ScanPoints, columns_to_records, format_of, parse_fields
from pipeline.scanfiles.factory import read_scan_file

__all__ = ["SCAN_SUFFIXES", "ScanPoints", "columns_to_records", "format_of", "parse_fields", "read_scan_file"]
