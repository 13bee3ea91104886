"""Configuration of the mining back end (tracklets, selection, merging, output) and its loader.

Every parameter carries CAMOT's value (``research/tracking.md`` 2.3-2.7, ``config/CAMOT.cfg``);
``default.toml`` next to this module documents each one. A config is a frozen tree of
dataclasses; ``load_config(path)`` overlays a user TOML file on the defaults and refuses unknown
keys, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from fleetmine.core.errors import MiningError

__all__ = [
    "MergeConfig",
    "MiningConfig",
    "OutputConfig",
    "SelectionConfig",
    "TrackletConfig",
    "load_config",
]


@dataclass(frozen=True, kw_only=True)
class TrackletConfig:
    """Tracklet proposals (2.3-2.6). Distances in metres, times in frames unless noted."""

    dt: float = 0.1  # s, used only when two frames share a timestamp
    process_noise: tuple[float, ...] = (0.5, 0.1, 0.5, 1.0, 1.0, 0.05, 0.05, 0.05)  # std of x y z vx vz w h l
    size_sigma: tuple[float, float, float] = (0.2, 0.2, 0.5)
    max_size: float = 4.0
    init_velocity_var: tuple[float, float] = (1.0, 45.0)
    association_cov_prior: float = 0.2
    gate_mahalanobis: float = 5.0
    gate_prediction_covariance: bool = False
    gate_box_iou: float = 0.3
    gate_size_similarity: float = 0.6
    gate_mask_iou: float = 0.25  # CAMOT: 0.5; see default.toml
    min_association_score: float = 0.02
    likelihood_max_det: float = 8.0  # m^4: the motion likelihood's normaliser uses min(det, this); CAMOT: 0 (off)
    likelihood_cap_disparity_px: float = 10.5  # > 0, stereo frames: the cap comes down to the det of an observation
    # straight ahead at this disparity on the frame's rig (f b / this metres away) where that is smaller; 0: off
    likelihood_cap_min_det: float = 3.4  # m^4: with likelihood_cap_disparity_px, the cap is at least this
    closing_kernel: int = 4
    adaptive_closing: bool = True
    mask_outlier_mahalanobis: float = 10.0
    max_prediction_points: int = 500
    min_mask_pixels: int = 40
    temporal_window: int = 5
    early_reject_frames: int = 2
    min_inliers_init: int = 3
    init_depth_range: tuple[float, float] = (1.0, 90.0)
    max_hole: int = 5
    hole_ratio: float = 0.2
    exit_rear: float = 1.3
    exit_far: float = 80.0
    exit_lateral: float = 0.3
    nms: bool = True
    nms_front: int = 4
    nms_threshold: float = 0.8
    nms_length_ratio: float = 0.7
    duplicate_box_iou: float = 0.9


@dataclass(frozen=True, kw_only=True)
class SelectionConfig:
    """Per-frame MAP selection (2.7), CAMOT.cfg values."""

    window: int = 10
    tau: float = 30.0
    w1: float = 0.8
    w2: float = 0.2
    e1: float = 2.0
    e2: float = 0.5
    branching: tuple[int, ...] = (10, 5, 2)
    full_camot_branching: bool = False
    glued_fraction: float = 0.5  # fleetmine: a tracklet whose observations were split (glued neighbours) in more
    glued_unary: float = 0.7     # than this fraction of its window's inliers has its unary x glued_unary (1 = off)
    components: bool = True      # fleetmine: search each connected component of the overlap graph on its own ...
    components_max_focal_baseline: float = 300.0  # ... on rigs with f b (px m) up to this only (0 = any rig)


@dataclass(frozen=True, kw_only=True)
class MergeConfig:
    """Post-processing merge of selected tracklets into tracks (2.9)."""

    gamma: float = 0.5
    lambda_min: float = 0.5
    min_track_frames: int = 1
    overlap: str = "tracklet"  # "tracklet": all frames of both tracklets count; "selected": selected frames only
    link_gap: int = 12  # fleetmine (CAMOT: no linking): link a track ending at t to one starting within (t, t + link_gap]; 0 = off
    link_overlap: int = 2  # ... or one starting up to this many frames before t ends (shared frames: the later track's)
    link_lateral_m: tuple[float, float] = (0.5, 0.02)  # lateral gate a + b z (z: depth where the later track starts)
    link_depth_m: tuple[float, float] = (1.0, 0.004)  # depth gate a + b z^2 (stereo depth error grows with z^2)
    link_extent_slack: float = 0.5  # the gates widen by this times the larger width (lateral) and length (depth)
    link_velocity_frames: int = 10  # last / first frames whose world positions give a track's velocity
    link_size_ratio: float = 1.5  # height and width of the two ends may differ by at most this factor
    link_static: bool = True  # also try "the object stood still" (no extrapolation) across the gap
    exclusive: bool = True  # fleetmine: never merge two groups that were selected as different objects in one frame
    exclusive_iou: float = 0.0  # ... i.e. with masks of IoU <= this there
    exclusive_frames: int = 5  # ... in at least this many common selected frames
    exclusive_distance_m: float = 1.0  # ... and with positions (camera x, z) more than this apart
    band_coast_frames: int = 8  # fleetmine (RGB-D): tracks ending / starting at the depth border band coast out of the
    band_coast_min_speed_px: float = 0.5  # image for up to this many frames, when moving outwards this fast (coasting.py)


@dataclass(frozen=True, kw_only=True)
class OutputConfig:
    """What the write-back produces."""

    annotation: str = "box"  # "box" (LINE_LOOP rectangle) or "outline" (mask contour)
    scene_lifetime_frames: float = 2.0
    known_min_probability: float = 0.0
    posterior_top_k: int = 5


@functools.cache
def _packaged_frontend() -> dict[str, Any]:
    """The ``[frontend]`` tables of the packaged ``default.toml`` (read once): the front end's defaults
    live there only, with the measurements behind them."""
    text = resources.files("fleetmine.mining").joinpath("default.toml").read_text()
    return dict(tomllib.loads(text).get("frontend", {}))


def _file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes ("missing" when it is not there), cached by path, size and mtime."""
    try:
        stat = path.stat()
    except OSError:
        return "missing"
    return _sha256_of(str(path.resolve()), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _sha256_of(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True, kw_only=True)
class MiningConfig:
    """The whole mining configuration; ``frontend`` is handed to ``FrontEndConfig.from_mapping``."""

    tracklets: TrackletConfig = field(default_factory=TrackletConfig)
    selection: SelectionConfig = field(default_factory=SelectionConfig)
    merging: MergeConfig = field(default_factory=MergeConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    frontend: Mapping[str, Any] = field(default_factory=lambda: copy.deepcopy(_packaged_frontend()))

    def __post_init__(self) -> None:
        _validate(self)

    def to_mapping(self) -> dict[str, Any]:
        out = {f.name: asdict(getattr(self, f.name)) for f in fields(self) if f.name != "frontend"}
        out["frontend"] = json.loads(json.dumps(dict(self.frontend), default=str))
        return out

    def digest(self) -> str:
        """SHA-256 (first 16 hex digits) of the canonical JSON of the config and of the contents of
        the weights files the front end loads (``FrontEndConfig.weight_files``; a missing file
        counts as missing): two runs with one digest ran the same settings and the same weights."""
        from fleetmine.mining.frontend.frame import FrontEndConfig

        weights = {role: _file_sha256(path) for role, path in
                   FrontEndConfig.from_mapping(self.frontend).weight_files().items()}
        text = json.dumps({"config": self.to_mapping(), "weights": weights}, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "<mapping>") -> MiningConfig:
        """Overlay ``data`` (``{section: {key: value}}``) on the defaults; unknown keys raise."""
        sections: dict[str, Any] = {}
        for name, value in data.items():
            if name == "frontend":
                sections[name] = dict(value)
                continue
            default = next((f for f in fields(cls) if f.name == name), None)
            if default is None:
                raise MiningError(f"{source}: unknown config section [{name}]; expected one of "
                                  f"{[f.name for f in fields(cls)]}")
            if not isinstance(value, Mapping):
                raise MiningError(f"{source}: [{name}] must be a table, not {value!r}")
            sections[name] = _overlay(default.default_factory(), value, f"{source} [{name}]")  # type: ignore[misc]
        return cls(**sections)


def _overlay(base: Any, values: Mapping[str, Any], where: str) -> Any:
    known = {f.name: f for f in fields(base)}
    changes: dict[str, Any] = {}
    for key, value in values.items():
        if key not in known:
            raise MiningError(f"{where}: unknown key {key!r}; known keys are {sorted(known)}")
        current = getattr(base, key)
        if isinstance(current, tuple):
            value = tuple(value)
        elif isinstance(current, bool) and not isinstance(value, bool):
            raise MiningError(f"{where}: {key} must be true or false, not {value!r}")
        elif isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif type(current) is not type(value):
            raise MiningError(f"{where}: {key} must be a {type(current).__name__}, not {value!r}")
        changes[key] = value
    return replace(base, **changes)


def _validate(config: MiningConfig) -> None:
    t, s, m, o = config.tracklets, config.selection, config.merging, config.output
    checks = [
        (t.temporal_window >= 2, f"tracklets.temporal_window must be >= 2, not {t.temporal_window}"),
        (t.min_inliers_init >= 1, f"tracklets.min_inliers_init must be >= 1, not {t.min_inliers_init}"),
        (len(t.process_noise) == 8, f"tracklets.process_noise needs 8 values, not {len(t.process_noise)}"),
        (t.dt > 0, f"tracklets.dt must be positive, not {t.dt}"),
        (s.window >= 0 and s.window % 2 == 0, f"selection.window must be even and >= 0, not {s.window}"),
        (s.tau > 0, f"selection.tau must be positive, not {s.tau}"),
        (0.0 < s.glued_unary <= 1.0 and 0.0 <= s.glued_fraction < 1.0,
         f"selection.glued_unary must lie in (0, 1] and glued_fraction in [0, 1), not {s.glued_unary}, {s.glued_fraction}"),
        (s.components_max_focal_baseline >= 0,
         f"selection.components_max_focal_baseline must be >= 0, not {s.components_max_focal_baseline}"),
        (len(s.branching) >= 1 and all(b >= 1 for b in s.branching),
         f"selection.branching must be positive integers, not {s.branching}"),
        (0.0 <= m.gamma <= 1.0, f"merging.gamma must lie in [0, 1], not {m.gamma}"),
        (0.0 <= m.lambda_min <= 1.0, f"merging.lambda_min must lie in [0, 1], not {m.lambda_min}"),
        (m.overlap in ("tracklet", "selected"), f"merging.overlap must be 'tracklet' or 'selected', not {m.overlap!r}"),
        (m.link_gap >= 0, f"merging.link_gap must be >= 0 frames, not {m.link_gap}"),
        (m.link_overlap >= 0, f"merging.link_overlap must be >= 0 frames, not {m.link_overlap}"),
        (m.link_extent_slack >= 0, f"merging.link_extent_slack must be >= 0, not {m.link_extent_slack}"),
        (min(*m.link_lateral_m, *m.link_depth_m) >= 0, "merging.link_lateral_m and link_depth_m must be non-negative"),
        (m.link_velocity_frames >= 2, f"merging.link_velocity_frames must be >= 2, not {m.link_velocity_frames}"),
        (m.link_size_ratio >= 1.0, f"merging.link_size_ratio must be >= 1, not {m.link_size_ratio}"),
        (0.0 <= m.exclusive_iou < 1.0, f"merging.exclusive_iou must lie in [0, 1), not {m.exclusive_iou}"),
        (m.exclusive_frames >= 1, f"merging.exclusive_frames must be >= 1, not {m.exclusive_frames}"),
        (m.exclusive_distance_m >= 0, f"merging.exclusive_distance_m must be >= 0, not {m.exclusive_distance_m}"),
        (o.annotation in ("box", "outline"), f"output.annotation must be 'box' or 'outline', not {o.annotation!r}"),
    ]
    for ok, message in checks:
        if not ok:
            raise MiningError(f"invalid mining config: {message}.")


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as err:
        raise MiningError(f"config file {str(path)!r} is not valid TOML: {err}") from err


def _merge_tables(base: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` overlaid on ``base``, sub-table by sub-table (the front end's [frontend.<section>])."""
    out = dict(base)
    for key, value in values.items():
        current = out.get(key)
        out[key] = {**current, **value} if isinstance(current, Mapping) and isinstance(value, Mapping) else value
    return out


def load_config(path: str | os.PathLike[str] | None = None) -> MiningConfig:
    """The defaults of ``default.toml``, overlaid with the TOML file at ``path`` when given."""
    default_text = resources.files("fleetmine.mining").joinpath("default.toml").read_text()
    config = MiningConfig.from_mapping(tomllib.loads(default_text), source="default.toml")
    if path is None:
        return config
    user = _read_toml(Path(path))
    merged = config.to_mapping()
    for section, values in user.items():
        if isinstance(values, Mapping) and isinstance(merged.get(section), dict):
            merged[section] = _merge_tables(merged[section], values) if section == "frontend" else {**merged[section], **values}
        else:
            merged[section] = values
    return MiningConfig.from_mapping(merged, source=repr(str(path)))
