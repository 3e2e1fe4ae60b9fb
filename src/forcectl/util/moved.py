"""The module paths of forcectl 0.1 that moved in the package layout of 0.2, kept importable for one
release: ``import forcectl.surfaces`` still works, gives the module at its new place
(:mod:`forcectl.task.surfaces`) and warns with a :class:`DeprecationWarning` naming that place.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType

__all__ = ["MOVED", "install"]

#: old module path -> new module path
MOVED: dict[str, str] = {
    "forcectl.atomic": "forcectl.util.atomic",
    "forcectl.yamlio": "forcectl.util.yamlio",
    "forcectl.outdir": "forcectl.util.outdir",
    "forcectl.interrupt": "forcectl.util.interrupt",
    "forcectl.robot": "forcectl.model.robot",
    "forcectl.model_error": "forcectl.model.model_error",
    "forcectl.surfaces": "forcectl.task.surfaces",
    "forcectl.reference": "forcectl.task.reference",
    "forcectl.redundancy": "forcectl.task.redundancy",
    "forcectl.workpiece": "forcectl.task.workpiece",
    "forcectl.refcache": "forcectl.task.refcache",
    "forcectl.forces": "forcectl.task.forces",
    "forcectl.compiled": "forcectl.kernels",
    "forcectl.sensors": "forcectl.plants.sensors",
    "forcectl.gain_advice": "forcectl.theory.advice",
    "forcectl.figures": "forcectl.results.figures",
    "forcectl.stream": "forcectl.results.stream",
    "forcectl.experiment": "forcectl.sim.experiment",
    "forcectl.loop": "forcectl.sim.loop",
    "forcectl.testbed": "forcectl.sim.testbed",
    "forcectl.preflight": "forcectl.sim.preflight",
    "forcectl.engine": "forcectl.studies.engine",
    "forcectl.sweep": "forcectl.studies.sweep",
    "forcectl.study": "forcectl.studies.study",
    "forcectl.gain_map": "forcectl.studies.gain_map",
    "forcectl.compare": "forcectl.studies.compare",
    "forcectl.study_figures": "forcectl.report.study_figures",
    "forcectl.gains_cli": "forcectl.cli.gains",
    "forcectl.sweep_cli": "forcectl.cli.sweep",
    "forcectl.docgen": "forcectl.cli.docgen",
    "forcectl.hardware.cli": "forcectl.cli.hardware",
}


class _MovedLoader(importlib.abc.Loader):
    def __init__(self, new: str) -> None:
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{spec.name} moved to {self.new}; the old path goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:  # the module at its new place is already executed
        pass


class _MovedFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path=None, target=None):
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _MovedLoader(new))


def install() -> None:
    """Put the finder of the moved paths first on :data:`sys.meta_path` (once)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _MovedFinder())
