"""The mining front end: one call per frame from image(s) to ``FrameData`` + classified observations.

depth (SGBM or sensor) -> organised cloud -> ground plane -> ego-motion -> proposals (registry)
-> observations (3D, covariance, geometric checks) -> thin upright ones narrowed in the image (stereo,
``thin.py``) -> class posterior (registry). The back end
(``fleetmine.mining.pipeline``) iterates ``FrontEnd.stream``: ``process`` of each frame in order,
the geometry part (``prepare``) of the next frames overlapped in a background thread by default.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from fleetmine.core.camera import CameraCalibration, StereoRig
from fleetmine.core.errors import ContractError, MiningError
from fleetmine.core.frames import RGBDFrame, StereoFrame
from fleetmine.mining.frontend.border import drop_slivers, extend_into_border, sensor_border
from fleetmine.mining.frontend.classify import DEFAULT_WEIGHTS, UniformClassifier, make_classifier
from fleetmine.mining.frontend.depth import (DepthConfig, StereoDepth, decode_pixels, depth_from_rgbd, fill_holes, median_depth,
                                              point_cloud, to_grey)
from fleetmine.mining.frontend.egomotion import OdometryConfig, PoseSource, VisualOdometry
from fleetmine.mining.frontend.far_head import DEFAULT_FAR_HEAD, FarHeadConfig
from fleetmine.mining.frontend.far_proposals import FarProposalConfig, WithFarProposals
from fleetmine.mining.frontend.far_split import FarSplitConfig
from fleetmine.mining.frontend.ground import GroundConfig, GroundEstimator, local_ground_map, vdisparity_pitch_height
from fleetmine.mining.frontend.observations import GeometryFilter
from fleetmine.mining.frontend.proposals import ProposalConfig, make_proposal_generator, options_into
from fleetmine.mining.frontend.thin import ThinConfig, narrow_thin
from fleetmine.mining.types import Classifier, FrameData, Observation, ProposalGenerator

__all__ = ["EGOMOTION_SOURCES", "Background", "FrontEnd", "FrontEndConfig", "blas_threads"]

log = logging.getLogger(__name__)
EGOMOTION_SOURCES = ("auto", "tf", "gps", "vo", "none")
STEPS = ("decode", "depth", "ground", "egomotion", "grid", "proposals", "classify")
GEOMETRY_STEPS = ("decode", "depth", "ground", "egomotion", "grid")  # FrontEnd.prepare: the overlapped part


@dataclass(frozen=True, kw_only=True)
class FrontEndConfig:
    """Front-end settings with CAMOT defaults.

    ``proposal_generator`` names a ``PROPOSAL_GENERATORS`` entry; ``proposal_options`` are its
    options when it is not ``ground_grid`` (e.g. ``(("weights", "maskrcnn.pt"),)``).
    ``egomotion``: ``auto`` (the given pose source, else visual odometry; ``mine_recording`` gives
    ``/tf`` when it moves, else ``/gps`` when its fixes are precise enough), ``tf`` or ``gps`` (that
    pose source is required), ``vo`` or ``none`` (identity poses).
    ``overlap``: ``FrontEnd.stream`` runs the geometry steps (decode, depth, ground, ego-motion) of
    the next ``prefetch_frames`` frames in a background thread while the caller's thread does
    proposals, classification and the back end of the current one; results equal ``overlap = false``.
    ``overlap_observe`` (with ``overlap``) moves proposals and classification into a second
    background thread too, so that the caller's thread only runs the back end.
    ``blas_threads``: while ``stream`` runs, numpy's BLAS uses at most this many threads (process
    wide, via threadpoolctl when installed; 0 leaves it). Its threads buy nothing for the small
    products here and, on 2 cores, doubled the proposal cost (70 -> 145 ms CPU per KITTI frame).
    ``opencv_threads``: while ``stream`` runs with overlap, OpenCV's parallel loops (SGBM 3-way,
    morphology) use at most this many threads (process wide; 0 leaves them). With overlap the two
    threads already fill 2 cores; OpenCV's extra workers only compete with the caller's thread
    (KITTI benchmark, 2 cores: 5.55 -> 6.06 frames/s, medians of 4 alternating runs).
    """

    depth: DepthConfig = field(default_factory=DepthConfig)
    ground: GroundConfig = field(default_factory=GroundConfig)
    proposals: ProposalConfig = field(default_factory=ProposalConfig)
    far_proposals: FarProposalConfig = field(default_factory=FarProposalConfig)
    far_split: FarSplitConfig = field(default_factory=FarSplitConfig)
    far_head: FarHeadConfig = field(default_factory=FarHeadConfig)
    thin: ThinConfig = field(default_factory=ThinConfig)
    geometry: GeometryFilter = field(default_factory=GeometryFilter)
    proposal_generator: str = "ground_grid"
    proposal_options: tuple[tuple[str, Any], ...] = ()
    classifier: str = "crop_cnn"
    classifier_weights: str | None = None
    classifier_options: tuple[tuple[str, Any], ...] = ()
    egomotion: str = "auto"
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    disparity_sigma_px: float = 0.5
    seed: int = 0
    overlap: bool = True
    overlap_observe: bool = False
    prefetch_frames: int = 2
    blas_threads: int = 1
    opencv_threads: int = 1

    def __post_init__(self) -> None:
        if self.egomotion not in EGOMOTION_SOURCES:
            raise MiningError(f"egomotion source {self.egomotion!r} is unknown; use one of {EGOMOTION_SOURCES}.")
        if self.blas_threads < 0:
            raise MiningError(f"blas_threads must be >= 0 (0: leave the BLAS thread pool as it is), got {self.blas_threads}.")
        if self.opencv_threads < 0:
            raise MiningError(f"opencv_threads must be >= 0 (0: leave OpenCV's threads as they are), got {self.opencv_threads}.")
        if self.prefetch_frames < 1:
            raise MiningError(f"prefetch_frames must be >= 1, got {self.prefetch_frames}.")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> FrontEndConfig:
        """From a TOML-shaped mapping::

            [depth]       half_resolution = true         # DepthConfig fields
            [ground]      camera_height_m = 1.2          # GroundConfig fields
            [proposals]   generator = "ground_grid"      # + ProposalConfig fields (or the generator's options)
            [geometry]    max_depth_m = 40.0             # GeometryFilter fields
            [far_proposals] enabled = true               # FarProposalConfig fields (stereo, far range)
            [far_split]   enabled = true                 # FarSplitConfig fields (pieces of far proposals)
            [far_head]    enabled = true                 # FarHeadConfig fields (learned far proposals)
            [thin]        enabled = true                 # ThinConfig fields (thin upright proposals narrowed)
            [classifier]  name = "crop_cnn"   weights = "my.pt"   top_k = 100   # + the classifier's options
            [egomotion]   source = "auto"                # + OdometryConfig fields
        """
        known = {"depth", "ground", "proposals", "far_proposals", "far_split", "far_head", "thin", "geometry", "classifier", "egomotion",
                 "seed", "disparity_sigma_px",
                 "overlap", "overlap_observe", "prefetch_frames", "blas_threads", "opencv_threads"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MiningError(f"the front-end configuration has unknown section(s) {unknown}; known: {sorted(known)}.")
        props = dict(data.get("proposals", {}))
        generator = str(props.pop("generator", "ground_grid"))
        ego = dict(data.get("egomotion", {}))
        classifier = dict(data.get("classifier", {}))
        return cls(
            depth=options_into(DepthConfig, data.get("depth", {}), "[depth]"),
            ground=options_into(GroundConfig, data.get("ground", {}), "[ground]"),
            proposals=options_into(ProposalConfig, props, "[proposals]") if generator == "ground_grid" else ProposalConfig(),
            far_proposals=options_into(FarProposalConfig, data.get("far_proposals", {}), "[far_proposals]"),
            far_split=options_into(FarSplitConfig, data.get("far_split", {}), "[far_split]"),
            far_head=options_into(FarHeadConfig, data.get("far_head", {}), "[far_head]"),
            thin=options_into(ThinConfig, data.get("thin", {}), "[thin]"),
            proposal_options=() if generator == "ground_grid" else tuple(sorted(props.items())),
            geometry=options_into(GeometryFilter, data.get("geometry", {}), "[geometry]"),
            proposal_generator=generator,
            classifier=str(classifier.pop("name", "crop_cnn")),
            classifier_weights=classifier.pop("weights", None),
            classifier_options=tuple(sorted(classifier.items())),
            egomotion=str(ego.pop("source", "auto")),
            odometry=options_into(OdometryConfig, ego, "[egomotion]"),
            disparity_sigma_px=float(data.get("disparity_sigma_px", 0.5)),
            seed=int(data.get("seed", 0)),
            overlap=bool(data.get("overlap", True)),
            overlap_observe=bool(data.get("overlap_observe", False)),
            prefetch_frames=int(data.get("prefetch_frames", 2)),
            blas_threads=int(data.get("blas_threads", 1)),
            opencv_threads=int(data.get("opencv_threads", 1)),
        )

    def weight_files(self) -> dict[str, Path]:
        """The weights files this front end loads, by role: the classifier's checkpoint (the packaged
        crop_cnn weights unless another is named), the far head's when it runs, and a proposal
        plug-in's ``weights`` option. ``MiningConfig.digest`` hashes their contents, so a retrained
        file changes the digest as a changed setting does."""
        files: dict[str, Path] = {}
        if self.classifier_weights is not None:
            files["classifier"] = Path(self.classifier_weights)
        elif self.classifier == "crop_cnn":
            files["classifier"] = DEFAULT_WEIGHTS
        if self.far_proposals.enabled and self.far_head.enabled:
            files["far_head"] = Path(self.far_head.weights) if self.far_head.weights else DEFAULT_FAR_HEAD
        plugin = dict(self.proposal_options).get("weights")
        if plugin:
            files["proposals"] = Path(str(plugin))
        return files


def _as_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB from grey (EuRoC, mono cameras), RGBA or RGB pixels."""
    import cv2

    if image.ndim == 2:
        return cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return np.ascontiguousarray(image[..., :3])
    return image


def _depth_limit(depth: np.ndarray) -> float:
    """The farthest valid depth of a frame (m; inf without any): a sensor's range limit (10 m for the Xtion)."""
    valid = depth[np.isfinite(depth)]
    return float(valid.max()) if valid.size else float("inf")


def _make_generator(config: FrontEndConfig) -> ProposalGenerator:
    if config.proposal_generator == "ground_grid":
        from fleetmine.mining.frontend.proposals import GroundGridProposals

        base: ProposalGenerator = GroundGridProposals(config.proposals, geometry=config.geometry, seed=config.seed)
    else:
        base = make_proposal_generator(config.proposal_generator, **dict(config.proposal_options))
    if config.far_proposals.enabled:
        limit = config.proposals.max_proposals if config.proposal_generator == "ground_grid" else None
        return WithFarProposals(base, config.far_proposals, geometry=config.geometry, seed=config.seed, limit=limit,
                                split=config.far_split, head=config.far_head)
    return base


def _make_classifier(config: FrontEndConfig) -> Classifier:
    if config.classifier == "crop_cnn" and config.classifier_weights is None and not DEFAULT_WEIGHTS.is_file():
        log.warning("the packaged crop_cnn weights %s are missing; using uniform posteriors", DEFAULT_WEIGHTS)
        return UniformClassifier()
    try:
        return make_classifier(config.classifier, config.classifier_weights, **dict(config.classifier_options))
    except TypeError as err:
        raise MiningError(f"classifier {config.classifier!r} does not take the options "
                          f"{sorted(dict(config.classifier_options))}: {err}") from err


@contextmanager
def blas_threads(limit: int) -> Iterator[None]:
    """At most ``limit`` BLAS threads (OpenBLAS, MKL) inside the block, process wide, through
    threadpoolctl; without threadpoolctl, or with ``limit`` 0, the pools are left as they are."""
    if limit <= 0:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        log.debug("threadpoolctl is not installed; the BLAS thread pool keeps its size")
        yield
        return
    with threadpool_limits(limits=limit, user_api="blas"):
        yield


@contextmanager
def opencv_threads(limit: int) -> Iterator[None]:
    """At most ``limit`` OpenCV worker threads inside the block (process wide); 0 leaves them."""
    import cv2

    if limit <= 0:
        yield
        return
    previous = cv2.getNumThreads()
    cv2.setNumThreads(min(limit, previous) if previous > 0 else limit)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


T = TypeVar("T")
R = TypeVar("R")
_END = object()


class Background(Generic[T, R]):
    """``work(item)`` for each item of ``source``, run in order in one daemon thread, at most
    ``depth`` results ahead of the consumer (a bounded queue).

    Iterating gives the results in order; an exception raised by ``source`` or ``work`` is raised
    by the iteration (with its traceback) after the results before it. ``close`` stops the thread
    after its current item, closes ``source`` (in the thread) and joins it; call it when the
    consumer stops early.
    """

    def __init__(self, source: Iterable[T], work: Callable[[T], R], *, depth: int = 2,
                 name: str = "fleetmine-background") -> None:
        if depth < 1:
            raise MiningError(f"a background stage needs a queue depth >= 1, got {depth}.")
        self._queue: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(source, work), name=name, daemon=True)
        self._thread.start()

    def _put(self, ok: bool, value: Any) -> bool:
        """Queue one result (False: the consumer closed the stage meanwhile)."""
        while not self._stop.is_set():
            try:
                self._queue.put((ok, value), timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, source: Iterable[T], work: Callable[[T], R]) -> None:
        items = iter(source)
        try:
            for item in items:
                if self._stop.is_set() or not self._put(True, work(item)):
                    return
            self._put(True, _END)
        except BaseException as err:  # handed to the consumer, which raises it
            self._put(False, err)
        finally:
            close = getattr(items, "close", None)
            if close is not None:
                close()

    def __iter__(self) -> Iterator[R]:
        while True:
            ok, value = self._queue.get()
            if not ok:
                self._stop.set()
                raise value
            if value is _END:
                return
            yield value

    def close(self) -> None:
        """Stop the thread after its current item and wait for it (emptying the queue meanwhile)."""
        self._stop.set()
        while self._thread.is_alive():
            try:
                while True:
                    self._queue.get_nowait()
            except queue.Empty:
                pass
            self._thread.join(0.05)


class FrontEnd:
    """Per-frame front end. ``timings`` sums wall seconds per step over all processed frames,
    ``cpu_timings`` the CPU seconds: of the whole process (all threads, robust to other load on the
    machine) for ``process``; of the step's own thread for ``stream`` with overlap, where the
    geometry steps run in a background thread beside the caller's (their wall times overlap)."""

    def __init__(self, config: FrontEndConfig | None = None, *, calibration: CameraCalibration | None = None,
                 rig: StereoRig | None = None, pose_source: PoseSource | None = None) -> None:
        self.config = config or FrontEndConfig()
        if self.config.egomotion in ("tf", "gps") and pose_source is None:
            topic = "/tf" if self.config.egomotion == "tf" else "/gps"
            raise MiningError(f"egomotion source {self.config.egomotion!r} needs a pose source (the recording has no usable {topic}?).")
        self.calibration = calibration if calibration is not None else (rig.left if rig is not None else None)
        self.rig = rig
        self.pose_source = pose_source if self.config.egomotion in ("auto", "tf", "gps") else None
        self.stereo = StereoDepth(self.config.depth)
        self.ground = GroundEstimator(self.config.ground)
        self.generator = _make_generator(self.config)
        self.classifier = _make_classifier(self.config)
        self._vo: VisualOdometry | None = None
        self.timings: dict[str, float] = dict.fromkeys(STEPS, 0.0)
        self.cpu_timings: dict[str, float] = dict.fromkeys(STEPS, 0.0)  # CPU seconds (see the class docstring)
        self._cpu_clock: Callable[[], float] = time.process_time
        self.overlapped = False  # True once ``stream`` ran with overlap (cpu_timings are per thread)
        self.frames = 0

    @contextmanager
    def _timed(self, step: str) -> Iterator[None]:
        clock = self._cpu_clock
        start, cpu = time.perf_counter(), clock()
        try:
            yield
        finally:
            self.timings[step] = self.timings.get(step, 0.0) + time.perf_counter() - start
            self.cpu_timings[step] = self.cpu_timings.get(step, 0.0) + clock() - cpu

    def _depth(self, frame: StereoFrame | RGBDFrame):
        """(image, depth, calibration, camera, baseline, v-disparity camera height, depth border band) of a frame."""
        if isinstance(frame, StereoFrame):
            rig = self.rig or frame.rig
            with self._timed("decode"):
                try:
                    left, right = decode_pixels(frame.left), decode_pixels(frame.right)
                except ContractError as err:
                    raise MiningError(f"the stereo frame at {frame.log_time_ns} ns does not decode: {err}") from err
            with self._timed("depth"):
                depth, disparity = self.stereo.depth_and_disparity(
                    left, right, focal_baseline=rig.focal_baseline, disparity=self.config.ground.vdisparity_check)
            reference_height = None if disparity is None else self._vdisparity_height(disparity, rig)
            return _as_rgb(left), depth, rig.left, frame.left.camera, rig.baseline, reference_height, (0, 0, 0, 0)
        if isinstance(frame, RGBDFrame):
            with self._timed("decode"):
                try:
                    image = decode_pixels(frame.color)
                except ContractError as err:
                    raise MiningError(f"the colour image at {frame.log_time_ns} ns does not decode: {err}") from err
            with self._timed("depth"):
                c = self.config.depth
                raw = depth_from_rgbd(frame, min_depth_m=c.min_depth_m, max_depth_m=c.max_depth_m)
                border = sensor_border(raw, c.sensor_border_px)
                depth = median_depth(raw, c.sensor_median)
                depth = fill_holes(depth, image, max_px=c.sensor_fill_px, colour_tol=c.sensor_fill_colour)
            calibration = self.calibration or frame.calibration
            return _as_rgb(image), depth, calibration, frame.color.camera, 0.0, None, border
        raise MiningError(f"the front end takes StereoFrame or RGBDFrame, not {type(frame).__name__}.")

    def _vdisparity_height(self, disparity: np.ndarray, rig: StereoRig) -> float | None:
        if not self.config.ground.vdisparity_check:
            return None
        found = vdisparity_pitch_height(disparity, fy=rig.left.fy, cy=rig.left.cy, baseline=rig.baseline,
                                        max_disparity=self.stereo.num_disparities(rig.focal_baseline))
        return None if found is None else found[1]

    def _pose(self, timestamp_ns: int, image: np.ndarray, depth: np.ndarray, calibration: CameraCalibration) -> np.ndarray:
        if self.pose_source is not None:
            return np.asarray(self.pose_source.pose(timestamp_ns), dtype=np.float64)
        if self.config.egomotion == "none":
            return np.eye(4)
        if self._vo is None:
            self._vo = VisualOdometry(calibration, self.config.odometry)
        return self._vo.update(to_grey(image), depth)

    def prepare(self, frame: StereoFrame | RGBDFrame, index: int) -> FrameData:
        """The geometry of one frame (decode, depth, cloud, ground plane, pose) as ``FrameData``.

        Depends on earlier frames only through the ground smoothing and visual odometry, so the
        frames must come in order; ``stream`` runs it in a background thread."""
        image, depth, calibration, camera, baseline, reference_height, border = self._depth(frame)
        with self._timed("ground"):
            points = point_cloud(depth, calibration)
            plane = self.ground.update(points, reference_height_m=reference_height)
            ground_map = None
            if plane is not None and baseline > 0 and self.config.ground.local_ground:  # indoor floors are flat
                # terrain is seen below the horizon: from 0.05 fy above the principal row (2.5 m high terrain
                # from 24 m on, 2 m from 10 m) down; the rows above hold walls, trees and sky
                first_row = max(0, int(calibration.cy - 0.05 * calibration.fy))
                ground_map = local_ground_map(points, plane, self.config.ground, first_row=first_row)
        with self._timed("egomotion"):
            pose = self._pose(frame.log_time_ns, image, depth, calibration)
        data = FrameData(index=index, timestamp_ns=frame.log_time_ns, camera=camera, calibration=calibration,
                         image=image, depth=depth, points=points, ground=plane, pose=pose,
                         disparity_sigma_px=self.config.disparity_sigma_px if baseline > 0 else 0.0,
                         baseline=baseline, ground_map=ground_map, depth_border=border)
        ahead = getattr(self.generator, "prepare", None)
        if ahead is not None and plane is not None:
            with self._timed("grid"):  # the proposals' frame-only work (the ground grid), off the caller's thread
                data.prepared.update(ahead(data))
        return data

    def observe(self, data: FrameData) -> list[Observation]:
        """Proposals of a prepared frame with their class posteriors (<= max proposals)."""
        with self._timed("proposals"):
            observations = self.generator.propose(data) if data.ground is not None else []
            observations = narrow_thin(observations, data, self.config.thin)  # stereo: poles, bollards fattened by SGBM
            if data.baseline == 0:  # sensor depth (RGB-D): its border band and its slivers at the range limit
                observations = extend_into_border(observations, data, data.depth_border)
                c = self.config.depth
                limit_m = _depth_limit(data.depth) if c.sensor_limit_width_px > 0 and observations else float("inf")
                observations = drop_slivers(observations, c.sensor_min_width_px, data.calibration.width,
                                            limit_width_px=c.sensor_limit_width_px, limit_depth_m=limit_m,
                                            limit_margin_m=c.sensor_limit_margin_m)
        with self._timed("classify"):
            if observations:
                posteriors = self.classifier.classify(data, observations)
                observations = [replace(o, class_posterior=p) for o, p in zip(observations, posteriors)]
        self.frames += 1
        return observations

    def process(self, frame: StereoFrame | RGBDFrame, index: int) -> tuple[FrameData, list[Observation]]:
        """Front end of one frame: its ``FrameData`` and classified observations (<= max proposals)."""
        data = self.prepare(frame, index)
        return data, self.observe(data)

    def stream(self, frames: Iterable[StereoFrame | RGBDFrame], *,
               overlap: bool | None = None) -> Iterator[tuple[FrameData, list[Observation]]]:
        """``process`` of every frame (indices 0, 1, ...), in order.

        With ``overlap`` (default: the config's) ``prepare`` runs up to ``prefetch_frames`` frames
        ahead in a background thread, which also iterates ``frames``; the results are the same as
        without. BLAS threads are limited to ``blas_threads`` until the generator ends (OpenCV's
        to ``opencv_threads`` while overlapped). An
        exception there is raised here, at the frame it happened in; closing the generator stops
        and joins the thread.
        """
        with blas_threads(self.config.blas_threads):
            if not (self.config.overlap if overlap is None else overlap):
                for index, frame in enumerate(frames):
                    yield self.process(frame, index)
                return
            with opencv_threads(self.config.opencv_threads):
                yield from self._overlapped(frames)

    def _overlapped(self, frames: Iterable[StereoFrame | RGBDFrame]) -> Iterator[tuple[FrameData, list[Observation]]]:
        self._cpu_clock, self.overlapped = time.thread_time, True
        depth = self.config.prefetch_frames
        prepared = Background(enumerate(frames), lambda item: self.prepare(item[1], item[0]),
                              depth=depth, name="fleetmine-frontend-prepare")
        observed = (Background(prepared, lambda data: (data, self.observe(data)), depth=depth,
                               name="fleetmine-frontend-observe") if self.config.overlap_observe else None)
        try:
            if observed is None:
                for data in prepared:
                    yield data, self.observe(data)
            else:
                yield from observed
        finally:
            if observed is not None:
                observed.close()
            prepared.close()
            self._cpu_clock = time.process_time

    def ms_per_frame(self, *, cpu: bool = False) -> dict[str, float]:
        """Mean wall (or process CPU) milliseconds per frame of each step (and ``total``)."""
        n = max(self.frames, 1)
        out = {k: 1000.0 * v / n for k, v in (self.cpu_timings if cpu else self.timings).items()}
        out["total"] = sum(out.values())
        return out
