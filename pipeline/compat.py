"""Old import paths of modules that moved into ``pipeline``'s sub-packages, kept working.

``import pipeline.colors`` (and every other path in :data:`MOVED`) gives the module at its new
place, the very same module object, with a ``DeprecationWarning`` naming the new path. Installed
once, when ``pipeline`` is first imported.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from collections.abc import Sequence
from types import ModuleType

#: old module path -> new module path
MOVED: dict[str, str] = {
    "pipeline.annotator_export": "pipeline.review.annotator_export",
    "pipeline.colors": "pipeline.pointcloud.colors",
    "pipeline.evaluate_log": "pipeline.evaluate.log",
    "pipeline.evaluate_parquet": "pipeline.evaluate.parquet",
    "pipeline.evaluate_scans": "pipeline.evaluate.scans",
    "pipeline.labelled_log": "pipeline.review.labelled_log",
    "pipeline.preset_advice": "pipeline.info.preset_advice",
    "pipeline.render": "pipeline.review.render",
    "pipeline.render_job": "pipeline.review.render_job",
    "pipeline.report": "pipeline.review.report",
    "pipeline.report_charts": "pipeline.review.report_charts",
    "pipeline.scanfiles.formats": "pipeline.scanfiles",
    "pipeline.sources.cloud_message": "pipeline.pointcloud.message",
    "pipeline.sources.records": "pipeline.records",
    "pipeline.tf_messages": "pipeline.tf.messages",
    "pipeline.tf_tree": "pipeline.tf.tree",
    "pipeline.uncertainty": "pipeline.label.uncertainty",
}


class MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Finds the old paths of :data:`MOVED` and loads each as the module at its new path."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        new = MOVED[spec.name]
        warnings.warn(f"{spec.name} moved to {new}", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the module was loaded at its new path."""


def install() -> None:
    """Put the finder on ``sys.meta_path`` once."""
    if not any(isinstance(f, MovedModuleFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedModuleFinder())
