"""harpnext's I/O and orchestration: sources, codecs, sinks, the label job, fleet, review tools, CLI.

It imports the model library ``harpnext``, never the reverse. Module paths from before the
sub-packages keep working through :mod:`pipeline.compat`.
"""

from pipeline import compat

compat.install()
