"""fleetmine.report: an HTML report of any stage's outputs, and Foxglove layouts (reads outputs only).

Public API::

    from fleetmine.report import build_report, write_layout
    result = build_report("fleetmine-demo/")          # -> fleetmine-demo/report.html
    write_layout("drive.mcap", "layout.json")         # Foxglove layout for the recording + sidecar

Importing this package loads neither torch nor matplotlib; they load when a report is built.
"""

from __future__ import annotations

from fleetmine.report.inputs import FolderContents, MiningRun, scan_folder
from fleetmine.report.layout import LayoutResult, foxglove_layout, write_layout
from fleetmine.report.render import REPORT_NAME, ReportResult, build_report

__all__ = ["REPORT_NAME", "FolderContents", "LayoutResult", "MiningRun", "ReportResult", "build_report",
           "foxglove_layout", "scan_folder", "write_layout"]
