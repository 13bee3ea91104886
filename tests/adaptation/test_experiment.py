"""The benchmark's experiment end to end at a micro size: every file and key the report reads."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest


@pytest.mark.slow
def test_micro_experiment_writes_the_summary(tmp_path: Path) -> None:
    from fleetmine.adaptation.experiment import quick_config, run_experiment
    from fleetmine.samples import WORLD

    config = replace(quick_config(), frames=6, source_seeds=(11,), source_steps=6, adapt_steps=2, eval_every=1,
                     setups=("source_only", "bn_stats", "self_detections", "tracks_subselection", "joint"),
                     start_from_bn_stats=True, threads=1)
    results = run_experiment(config, tmp_path / "work", tmp_path / "out", world=WORLD)
    assert [r.name for r in results] == list(config.setups)
    data = json.loads((tmp_path / "out" / "adaptation.json").read_text())
    assert data["fleetmine"] == "adaptation" and data["version"] == 1 and data["plot"] == "ap_curves.png"
    assert data["iou"] == {"car": 0.7, "default": 0.5} and data["seconds"] > 0
    for name in config.setups:
        curve = data["setups"][name]["curve"]
        assert [p["step"] for p in curve] == [0, 1, 2]
        assert set(curve[0]["ap"]) == {"car", "pedestrian", "cyclist"}
    # fine-tuning starts from the BN-adapted source: step 0 equals the bn_stats point
    assert data["setups"]["tracks_subselection"]["curve"][0]["ap"] == data["setups"]["bn_stats"]["curve"][0]["ap"]
    assert (tmp_path / "out" / "ap_curves.png").stat().st_size > 1000
