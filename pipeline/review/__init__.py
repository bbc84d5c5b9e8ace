"""Tools around a labelled log for people who review it.

``labelled_log`` reads a labelled MCAP or Parquet back scan by scan; ``colors`` holds the class
colours; ``render`` / ``render_job`` draw a scan; ``report`` / ``report_charts`` make the HTML page;
``uncertainty`` ranks scans for review; ``annotator_export`` writes them out for annotators.
"""
