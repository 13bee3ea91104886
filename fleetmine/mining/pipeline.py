"""``mine_recording``: unified MCAP -> front end -> back end -> sidecar MCAP + track collection.

The recording's sensor set is detected: a stereo pair (``<x>left`` / ``<x>right`` image topics,
``cam_left``/``cam_right`` preferred) uses stereo depth, a camera with ``/<cam>/depth`` uses its
sensor depth. A recording with neither (a single camera) is refused with a MiningError: the
CAMOT observations need metric depth. Ego-motion (``egomotion = "auto"``) comes from ``/tf`` when
it moves, else from ``/gps`` fixes precise enough (``gps_max_std_m``), else from the front end's
visual odometry; ``MiningResult.sensors.egomotion`` says which.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fleetmine.core import contract as c
from fleetmine.core.errors import ContractError, MiningError
from fleetmine.core.mcapio import RecordingReader
from fleetmine.mining.output.collection import write_collection
from fleetmine.mining.config import MiningConfig, load_config
from fleetmine.mining.output.records import build_records
from fleetmine.mining.backend.session import MiningSession, SessionResult, Statistics
from fleetmine.mining.output.summary import write_summary
from fleetmine.mining.types import FrameData, Observation
from fleetmine.mining.output.writeback import write_sidecar

if TYPE_CHECKING:
    from fleetmine.mining.frontend.egomotion import PoseSource
    from fleetmine.mining.frontend.frame import FrontEndConfig

__all__ = ["MiningResult", "ProgressCallback", "SensorSetup", "detect_sensors", "mine_frames", "mine_recording"]

log = logging.getLogger(__name__)
ProgressCallback = Callable[[int, int], None]  # (frames done, frames total; 0 when unknown)


@dataclass(frozen=True, kw_only=True)
class SensorSetup:
    """How a recording is mined: ``kind`` "stereo" (camera = left, right = its mate) or "rgbd"."""

    kind: str
    camera: str
    right: str | None = None
    egomotion: str = ""  # where the poses came from: "tf", "gps", "vo" or "none" (set once mining starts)
    pair_tolerance_ns: int | None = None  # stereo / RGB-D pairing tolerance (None: half the frame period)


@dataclass(frozen=True, kw_only=True)
class MiningResult:
    """Where the outputs are and what the run counted and cost.

    ``seconds`` holds wall seconds per stage (front-end steps, tracklets, selection, merging,
    write-back, total), ``cpu_seconds`` the process CPU seconds of the same stages (robust to other
    load on the machine; all threads counted); ``statistics`` the counts of the paper's Table 1.
    With ``overlapped`` the front end's geometry steps ran in a background thread beside the other
    stages: every stage's wall and CPU seconds are then those of the thread it ran in (the stage
    walls add up to more than ``total``; ``total`` CPU is still the whole process).
    """

    sidecar: Path
    collection: Path
    recording: str
    statistics: Statistics
    seconds: dict[str, float]
    config_digest: str
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    classes: tuple[str, ...] = ()
    sensors: SensorSetup | None = None
    proposal_boxes: dict[int, list[tuple[float, float, float, float]]] = field(default_factory=dict, repr=False)
    overlapped: bool = False

    @property
    def frames_per_second(self) -> float:
        total = self.seconds.get("total", 0.0)
        return self.statistics.frames / total if total > 0 else 0.0


def detect_sensors(reader: RecordingReader, camera: str | None = None) -> SensorSetup:
    """Stereo pair or RGB-D camera of a recording (``camera`` picks one when given)."""
    topics = reader.topics()
    cameras = reader.cameras()
    with_depth = [cam for cam in cameras if c.depth_topic(cam) in topics]
    pairs = [(cam, cam[: -len("left")] + "right") for cam in cameras
             if cam.endswith("left") and cam[: -len("left")] + "right" in cameras]
    pairs.sort(key=lambda p: (p[0] != "cam_left", p[0]))
    if camera is not None:
        if camera not in cameras:
            raise MiningError(f"{str(reader.path)!r} has no camera {camera!r}; cameras: {cameras}.")
        if camera in with_depth:
            return SensorSetup(kind="rgbd", camera=camera)
        for left, right in pairs:
            if camera == left:
                return SensorSetup(kind="stereo", camera=left, right=right)
        raise MiningError(f"camera {camera!r} of {str(reader.path)!r} has neither a stereo mate nor a depth topic; "
                          "mining needs stereo or RGB-D depth.")
    if pairs:
        return SensorSetup(kind="stereo", camera=pairs[0][0], right=pairs[0][1])
    if with_depth:
        return SensorSetup(kind="rgbd", camera=with_depth[0])
    raise MiningError(f"{str(reader.path)!r} has cameras {cameras} but no stereo pair (<name>left/<name>right) and no "
                      "/<camera>/depth topic; CAMOT-style mining needs metric depth, so mono recordings are not mined.")


def _pose_source(reader: RecordingReader, frame_id: str, config: FrontEndConfig) -> tuple[PoseSource | None, str]:
    """The pose source for ``config.egomotion`` and its name: ``/tf`` when it moves (auto, tf), else
    ``/gps`` (auto: when every fix reports a horizontal std <= ``gps_max_std_m``; gps: any fixes),
    else None and "vo" (the front end's visual odometry) or "none"."""
    from fleetmine.mining.frontend.egomotion import TfPoseSource

    wanted = config.egomotion
    if wanted in ("vo", "none"):
        return None, wanted
    static = list(reader.transforms(static=True))
    if wanted in ("auto", "tf"):
        try:
            dynamic = list(reader.transforms())
            source = TfPoseSource(dynamic, camera_frame=frame_id, static=static) if dynamic else None
        except (MiningError, ContractError) as err:
            log.info("no usable /tf poses for %r (%s)", frame_id, err)
            source = None
        if source is not None and source.has_motion:
            return source, "tf"
        if wanted == "tf":
            return None, "tf"  # the front end refuses this with a clear error
    gps = _gps_source(reader, frame_id, static, config, required=wanted == "gps")
    if gps is not None:
        return gps, "gps"
    return None, "gps" if wanted == "gps" else "vo"


def _gps_source(reader: RecordingReader, frame_id: str, static: list, config: FrontEndConfig, *,
                required: bool) -> PoseSource | None:
    from fleetmine.mining.frontend.egomotion import GpsFix, GpsPoseSource, static_between

    fixes = []
    try:
        for message in reader.messages([c.GPS]):
            fix = message.decode()
            cov = list(fix.position_covariance)
            std = float(np.sqrt(max(cov[0], cov[4]))) if len(cov) == 9 and fix.position_covariance_type else None
            fixes.append(GpsFix(timestamp_ns=message.log_time_ns, latitude=fix.latitude, longitude=fix.longitude,
                                altitude=fix.altitude, frame_id=fix.frame_id or "gps", horizontal_std_m=std))
    except ContractError as err:
        if required:
            raise MiningError(f"the /gps fixes of {str(reader.path)!r} do not decode: {err}") from err
        log.info("the /gps fixes of %r do not decode (%s); using visual odometry", str(reader.path), err)
        return None
    if len(fixes) < 2:
        return None
    limit = config.odometry.gps_max_std_m
    if not required and any(f.horizontal_std_m is None or f.horizontal_std_m > limit for f in fixes):
        log.info("the /gps fixes of %r are not precise enough for ego-motion (std > %.2f m or unknown); "
                 "using visual odometry", str(reader.path), limit)
        return None
    mount = static_between(static, frame_id, fixes[0].frame_id)  # camera -> fix frame (x forward, y left, z up)
    if mount is None:
        log.info("no static transform from %r to the GPS frame %r; assuming a forward-looking camera at the antenna",
                 frame_id, fixes[0].frame_id)
    source = GpsPoseSource(fixes, camera_in_vehicle=mount, min_travel_m=config.odometry.gps_min_travel_m)
    return source if source.moved or required else None


def _recording_id(path: Path) -> str:
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.stem
    return re.sub(r"[^A-Za-z0-9_.\-]", "_", stem) or "recording"


def _frame_stream(reader: RecordingReader, setup: SensorSetup, fe_config: FrontEndConfig,
                  timings: dict[str, float], cpu_timings: dict[str, float], classes_out: list[str],
                  egomotion_out: list[str]) -> Iterator[tuple[FrameData, list[Observation]]]:
    from fleetmine.mining.frontend.frame import FrontEnd

    if setup.kind == "stereo":
        rig = reader.stereo_rig(setup.camera, setup.right or "")
        pose_source, egomotion = _pose_source(reader, rig.left.frame_id, fe_config)
        frontend = FrontEnd(fe_config, rig=rig, pose_source=pose_source)
        frames: Iterable = reader.stereo_frames(setup.camera, setup.right or "", tolerance_ns=setup.pair_tolerance_ns)
    else:
        calibration = reader.calibration(setup.camera)
        pose_source, egomotion = _pose_source(reader, calibration.frame_id, fe_config)
        frontend = FrontEnd(fe_config, calibration=calibration, pose_source=pose_source)
        frames = reader.rgbd_frames(setup.camera, tolerance_ns=setup.pair_tolerance_ns)
    classes_out.extend(getattr(frontend.classifier, "classes", ()))
    egomotion_out.append(egomotion)
    stream = frontend.stream(frames)
    try:
        yield from stream
    except MiningError as err:
        raise MiningError(f"mining {str(reader.path)!r} failed: {err}") from err
    except ContractError as err:
        raise MiningError(f"{str(reader.path)!r} does not read as a unified recording: {err}") from err
    finally:
        stream.close()
        timings.update({f"frontend.{k}": v for k, v in frontend.timings.items()})
        cpu_timings.update({f"frontend.{k}": v for k, v in getattr(frontend, "cpu_timings", {}).items()})


def mine_frames(frames: Iterable[tuple[FrameData, Sequence[Observation]]], out_dir: str | os.PathLike[str], *,
                recording: str, source: str, config: MiningConfig | None = None, classes: Sequence[str] = (),
                progress: ProgressCallback | None = None, total: int = 0, overwrite: bool = False,
                extra_seconds: dict[str, float] | None = None, keep_proposals: bool = False,
                extra_cpu_seconds: dict[str, float] | None = None, concurrent_stream: bool = False) -> MiningResult:
    """The back end and write-back over any stream of (FrameData, observations), e.g. oracle ones.

    ``classes`` may be a list that the stream fills while it starts (the front end's classes);
    ``keep_proposals`` keeps every frame's proposal boxes (by score) in the result, for proposal recall.
    ``concurrent_stream``: the stream works in another thread meanwhile (the overlapped front end);
    the back-end stages' CPU seconds are then those of this thread (``time.thread_time``).
    """
    config = config or load_config()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sidecar = out / f"{recording}.tracks.mcap"
    if sidecar.exists() and not overwrite:
        raise FileExistsError(f"{str(sidecar)!r} exists; refusing to overwrite it")
    start, cpu = time.perf_counter(), time.process_time()
    session = MiningSession(config, cpu_clock=time.thread_time if concurrent_stream else time.process_time)
    proposal_boxes: dict[int, list[tuple[float, float, float, float]]] = {}
    for done, (frame, observations) in enumerate(frames, start=1):
        session.update(frame, observations)
        if keep_proposals:
            proposal_boxes[frame.index] = [o.box for o in sorted(observations, key=lambda o: -o.score)]
        if progress is not None:
            progress(done, total)
    result = session.finish()
    if not result.frames:
        raise MiningError(f"recording {source!r} gave no frames to mine.")
    return _write_outputs(result, out, sidecar, recording=recording, source=source, config=config,
                          classes=tuple(classes), start=(start, cpu), overwrite=overwrite,
                          extra_seconds=extra_seconds if extra_seconds is not None else {},
                          extra_cpu=extra_cpu_seconds if extra_cpu_seconds is not None else {},
                          proposal_boxes=proposal_boxes, overlapped=concurrent_stream)


def _write_outputs(result: SessionResult, out: Path, sidecar: Path, *, recording: str, source: str,
                   config: MiningConfig, classes: tuple[str, ...], start: tuple[float, float], overwrite: bool,
                   extra_seconds: dict[str, float], extra_cpu: dict[str, float], proposal_boxes: dict,
                   overlapped: bool = False) -> MiningResult:
    t0, c0 = time.perf_counter(), time.process_time()
    records = build_records(result, classes, config.output)
    known = sum(1 for s in records.summaries if s.known)
    stats = Statistics(frames=len(result.frames), proposals=sum(result.proposals_per_frame.values()),
                       tracklets=result.tracklets, selected=result.selected, tracks=len(result.tracks),
                       known=known, unknown=len(result.tracks) - known)
    digest = config.digest()  # hashes the weights files too: once per run
    write_sidecar(sidecar, result, records, source=source, config=config.output, overwrite=overwrite,
                  metadata={"config_digest": digest, "recording": recording, "classes": ",".join(classes)})
    collection = out / "collection"
    write_collection(collection, recording, result, records, stats)
    end, cpu_end = time.perf_counter(), time.process_time()
    seconds = {**extra_seconds, **result.seconds, "writeback": end - t0}
    cpu = {**extra_cpu, **result.cpu_seconds, "writeback": cpu_end - c0}
    for table, total in ((seconds, end - start[0]), (cpu, cpu_end - start[1])):
        table["backend"] = sum(v for k, v in table.items() if not k.startswith("frontend."))
        table["total"] = total
    return MiningResult(sidecar=sidecar, collection=collection, recording=recording, statistics=stats,
                        seconds=seconds, config_digest=digest, classes=classes, proposal_boxes=proposal_boxes,
                        cpu_seconds=cpu, overlapped=overlapped)


def mine_recording(mcap_path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
                   config: MiningConfig | None = None, progress: ProgressCallback | None = None,
                   camera: str | None = None, overwrite: bool = False, keep_proposals: bool = False,
                   pair_tolerance_ns: int | None = None, recording: str | None = None) -> MiningResult:
    """Mine one unified MCAP recording into ``out_dir``: ``<recording>.tracks.mcap`` and the
    collection rows under ``out_dir/collection`` (partition ``recording=<recording>``, by default
    the file stem), and the run's counts and timings in ``<recording>.mining.json``
    (``fleetmine.mining.output.summary``). ``pair_tolerance_ns``: how far apart (ns) the two images of a
    stereo / RGB-D frame may be (default: half the camera's frame period;
    ``RecordingReader.stereo_frames``)."""
    path = Path(mcap_path)
    if not path.is_file():
        raise FileNotFoundError(f"recording {str(path)!r} does not exist")
    config = config or load_config()
    from fleetmine.mining.frontend.frame import FrontEndConfig

    fe_config = FrontEndConfig.from_mapping(config.frontend)
    with RecordingReader(path) as reader:
        setup = dataclasses.replace(detect_sensors(reader, camera), pair_tolerance_ns=pair_tolerance_ns)
        image_topic = c.image_topic(setup.camera)
        total = reader.message_counts().get(image_topic, 0)
        timings: dict[str, float] = {}
        cpu_timings: dict[str, float] = {}
        classes: list[str] = []
        egomotion: list[str] = []
        stream = _frame_stream(reader, setup, fe_config, timings, cpu_timings, classes, egomotion)
        start, cpu = time.perf_counter(), time.process_time()
        try:
            result = mine_frames(stream, out_dir, recording=recording or _recording_id(path), source=str(path), config=config,
                                 classes=classes, progress=progress, total=total, overwrite=overwrite,
                                 extra_seconds=timings, keep_proposals=keep_proposals, extra_cpu_seconds=cpu_timings,
                                 concurrent_stream=fe_config.overlap)
        finally:
            stream.close()
    seconds, cpu_seconds = dict(result.seconds), dict(result.cpu_seconds)
    seconds["total"], cpu_seconds["total"] = time.perf_counter() - start, time.process_time() - cpu
    final = MiningResult(sidecar=result.sidecar, collection=result.collection, recording=result.recording,
                        statistics=result.statistics, seconds=seconds, config_digest=result.config_digest,
                        classes=result.classes, sensors=dataclasses.replace(setup, egomotion=egomotion[0] if egomotion else ""),
                        proposal_boxes=result.proposal_boxes, cpu_seconds=cpu_seconds, overlapped=result.overlapped)
    write_summary(final, out_dir, source=str(path))
    return final
