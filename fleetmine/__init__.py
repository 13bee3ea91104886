"""fleetmine: fleet recordings -> unified MCAP -> mined object tracks -> object collection.

The import package is flat: ``fleetmine.core`` is the shared vocabulary; ``ingest``, ``mining``,
``discovery``, ``adaptation`` and ``fleet`` are the stages, each importing only ``core`` and the
public API of earlier stages (``tests/test_import_graph.py`` enforces it).
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["__version__"]
