"""The controller you simulate is the controller you deploy: a scenario's control sample as a
standalone C library (:func:`export_library`, ``eelume export``; docs/export.md)."""

from eelume.export.library import (
    MIN_SAMPLES,
    ExportedLibrary,
    Verification,
    export_library,
    export_setup,
    load_setup,
    verify_library,
    write_timing,
)

__all__ = [
    "MIN_SAMPLES",
    "ExportedLibrary",
    "Verification",
    "export_library",
    "export_setup",
    "load_setup",
    "verify_library",
    "write_timing",
]
