"""Tools around a labelled log for people who review it.

``labelled_log`` reads a labelled MCAP or Parquet back scan by scan; ``render`` / ``render_job``
draw a scan; ``report`` / ``report_charts`` make the HTML page; ``uncertainty`` ranks scans for
review; ``annotator_export`` writes them out for annotators. Class colours live in
``pipeline.pointcloud.colors``, beside the cloud fields they fill.
"""
