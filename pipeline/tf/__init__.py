"""Poses from a log's ``/tf`` and ``/tf_static``.

``messages`` reads the TF messages; ``tree`` holds the frame tree and answers pose queries.
"""
