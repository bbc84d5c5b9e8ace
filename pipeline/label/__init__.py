"""The labelling job: a log's LiDAR clouds read, batched through the Segmenter, written labelled.

``run_label(LabelOptions(...))`` is the whole job; ``TopicPlan`` decides per topic how its clouds are
decoded and scaled; ``io_on_threads`` says whether the job's I/O runs on threads beside the device.
"""

from pipeline.label.network import resolve_weights
from pipeline.label.options import LabelOptions, LabelSummary
from pipeline.label.plan import TopicPlan
from pipeline.label.run import io_on_threads, run_label

__all__ = ["LabelOptions", "LabelSummary", "TopicPlan", "io_on_threads", "resolve_weights", "run_label"]
