"""
Deployment: the deterministic actor of a trained MVRL model as an ONNX graph (:func:`export_onnx`) or a
``torch.export`` program (:func:`export_program`), and :class:`PolicyRunner`, which keeps the history windows
between steps in plain numpy (see ``docs/export.md``).
"""

from sb3_mvrl.export.exporters import (
    ExportableActor,
    ObservationNormalization,
    ProgramActor,
    copy_runner,
    example_inputs,
    export_onnx,
    export_program,
    load_program,
    make_exportable,
)
from sb3_mvrl.export.runner import INPUT_NAMES, OUTPUT_NAMES, OnnxActor, PolicyRunner, Windows

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "ExportableActor",
    "ObservationNormalization",
    "OnnxActor",
    "PolicyRunner",
    "ProgramActor",
    "Windows",
    "copy_runner",
    "example_inputs",
    "export_onnx",
    "export_program",
    "load_program",
    "make_exportable",
]
