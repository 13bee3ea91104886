"""Quality floors shared by ``test_quality.py`` (small drive) and ``test_quality_full.py`` (full size):
each entry stores the measured figure, its margin, and the floor and ceiling a run is held between."""

from __future__ import annotations

from collections.abc import Mapping

import pytest


def assert_consistent(name: str, entry: Mapping, max_margin: float) -> None:
    """floor = measured - margin, ceiling = min(1, measured + margin), 0 < margin <= ``max_margin``; a
    recall's ``count`` ("hits/total") gives its measured value."""
    assert 0 < entry["margin"] <= max_margin, (name, entry)
    assert entry["floor"] == pytest.approx(round(entry["measured"] - entry["margin"], 3), abs=1e-9), (name, entry)
    assert entry["ceiling"] == pytest.approx(min(1.0, round(entry["measured"] + entry["margin"], 3)), abs=1e-9), (name, entry)
    if "count" in entry:
        hits, total = (int(v) for v in entry["count"].split("/"))
        assert entry["measured"] == pytest.approx(hits / total, abs=5e-4), (name, entry)


def assert_within(figures: Mapping[str, float], entries: Mapping[str, Mapping], report, floor_file: str) -> None:
    """Every figure of ``entries`` at or above its floor and at or below its ceiling."""
    low = {k: (round(figures[k], 3), e["floor"]) for k, e in entries.items() if not figures[k] >= e["floor"]}
    assert not low, f"figures below their floor (now, floor): {low}\n{report}"
    high = {k: (round(figures[k], 3), e["ceiling"]) for k, e in entries.items() if not figures[k] <= e["ceiling"]}
    assert not high, (f"figures above their ceiling (now, ceiling): {high}; if the pipeline improved, re-measure "
                      f"and raise the entries in {floor_file}, else the evaluation inflates\n{report}")
