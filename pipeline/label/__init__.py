"""The labelling job: a log's LiDAR clouds read, batched through the Segmenter, written labelled.

``run_label(LabelOptions(...))`` is the whole job; ``TopicPlan`` decides per topic how its clouds are
decoded and scaled; ``io_on_threads`` says whether the job's I/O runs on threads beside the device.
"""

from pipeline.label.run import (
    LabelOptions,
    LabelSummary,
    TopicPlan,
    io_on_threads,
    resolve_weights,
    run_label,
)

__all__ = ["LabelOptions", "LabelSummary", "TopicPlan", "io_on_threads", "resolve_weights", "run_label"]
