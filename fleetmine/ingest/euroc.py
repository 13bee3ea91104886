"""EuRoC MAV / ASL dataset folder (``mav0/``) -> unified MCAP.

Layout: ``mav0/cam{0,1}/data.csv`` (``#timestamp [ns],filename``), ``data/<ns>.png`` (mono8,
unrectified) and ``sensor.yaml`` (resolution, ``intrinsics: [fu, fv, cu, cv]``, radial-tangential
``distortion_coefficients``, ``T_BS`` body <- sensor); ``imu0/`` optional. Images pass through as
PNG. Calibrations follow the ROS CameraInfo convention for raw images: K and D of the camera, and
for a stereo pair R and P from OpenCV's ``stereoRectify`` (so the rig's baseline is in P). The rig
goes on ``/tf_static`` as ``body -> cam_left / cam_right / imu0``. cam0 -> ``cam_left``, cam1 ->
``cam_right``.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from fleetmine.core.camera import CameraCalibration
from fleetmine.core.errors import ContractError, IngestError
from fleetmine.core.geometry import Transform
from fleetmine.ingest.base import Sink, StaticRepeater
from fleetmine.ingest.common import (
    Event,
    check_size,
    merge_events,
    open_png,
    pass_png,
    read_text,
)
from fleetmine.ingest.textparse import parse_csv_rows

__all__ = ["EurocSource", "SensorYaml", "parse_sensor_yaml"]

CAMERAS: Mapping[str, str] = {"cam0": "cam_left", "cam1": "cam_right"}
_DISTORTION = {"radial-tangential": "plumb_bob", "radtan": "plumb_bob", "equidistant": "kannala_brandt"}


@dataclass(frozen=True, kw_only=True, eq=False)
class SensorYaml:
    """The parts of an ASL ``sensor.yaml`` that ingest uses (T_BS maps sensor points into the body)."""

    path: str
    t_bs: npt.NDArray[np.float64]
    width: int = 0
    height: int = 0
    intrinsics: tuple[float, float, float, float] | None = None
    distortion_model: str = ""
    distortion: tuple[float, ...] = ()


def _load_yaml(text: str, path: str) -> dict[str, Any]:
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    body = "\n".join("" if ln.startswith("%YAML:") else ln for ln in text.splitlines())  # OpenCV-style header
    try:
        data = YAML(typ="safe", pure=True).load(io.StringIO(body))
    except YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else ""
        raise IngestError(f"{path!r}{where} is not valid YAML: {getattr(err, 'problem', err)}.") from err
    if not isinstance(data, dict):
        raise IngestError(f"{path!r} is not a YAML mapping of sensor fields.")
    return data


def _finite_number(v: object) -> bool:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:  # an int beyond float range
        return False


def _numbers(data: dict[str, Any], key: str, n: int | None, path: str) -> list[float]:
    value = data.get(key)
    if isinstance(value, dict):
        value = value.get("data")
    if not isinstance(value, list) or (n is not None and len(value) != n) or \
            not all(_finite_number(v) for v in value):
        expected = f"{n} numbers" if n is not None else "a list of numbers"
        raise IngestError(f"{path!r}: {key} must be {expected}, found {str(value)[:60]!r}.")
    return [float(v) for v in value]


def parse_sensor_yaml(text: str, path: str | Path, *, camera: bool) -> SensorYaml:
    """Parse an ASL ``sensor.yaml``; ``camera`` requires resolution, intrinsics and distortion."""
    p = str(path)
    data = _load_yaml(text, p)
    t_bs = np.array(_numbers(data, "T_BS", 16, p)).reshape(4, 4)
    if not camera:
        return SensorYaml(path=p, t_bs=t_bs)
    width, height = (int(v) for v in _numbers(data, "resolution", 2, p))
    fu, fv, cu, cv = _numbers(data, "intrinsics", 4, p)
    model = str(data.get("distortion_model", ""))
    if model not in _DISTORTION:
        raise IngestError(f"{p!r}: distortion_model {model!r} is not one of {sorted(_DISTORTION)}.")
    coeffs = tuple(_numbers(data, "distortion_coefficients", None, p))
    if width <= 0 or height <= 0 or fu <= 0 or fv <= 0:
        raise IngestError(f"{p!r}: resolution and focal lengths must be positive.")
    return SensorYaml(path=p, t_bs=t_bs, width=width, height=height, intrinsics=(fu, fv, cu, cv),
                      distortion_model=_DISTORTION[model], distortion=coeffs)


def _k(sensor: SensorYaml) -> npt.NDArray[np.float64]:
    assert sensor.intrinsics is not None
    fu, fv, cu, cv = sensor.intrinsics
    return np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])


def _d(sensor: SensorYaml) -> npt.NDArray[np.float64]:
    d = np.array(sensor.distortion)
    return np.concatenate([d, np.zeros(5 - d.size)]) if sensor.distortion_model == "plumb_bob" and d.size == 4 else d


def calibrations(sensors: Mapping[str, SensorYaml]) -> dict[str, CameraCalibration]:
    """Per camera folder: K, D raw; R, P from stereoRectify when both cam0 and cam1 exist."""
    out: dict[str, CameraCalibration] = {}
    rect: dict[str, tuple[Any, Any]] = {}
    if {"cam0", "cam1"} <= set(sensors) and all(s.distortion_model == "plumb_bob" for s in sensors.values()):
        s0, s1 = sensors["cam0"], sensors["cam1"]
        t_c1_c0 = np.linalg.inv(s1.t_bs) @ s0.t_bs
        try:
            r1, r2, p1, p2, *_ = cv2.stereoRectify(_k(s0), _d(s0), _k(s1), _d(s1), (s0.width, s0.height),
                                                   t_c1_c0[:3, :3].copy(), t_c1_c0[:3, 3].reshape(3, 1).copy(), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
        except cv2.error as err:  # e.g. a distortion vector of a length OpenCV does not take
            raise IngestError(f"{s0.path!r} and {s1.path!r} give no stereo rectification: "
                              f"{str(err).strip().splitlines()[-1]}.") from err
        rect = {"cam0": (r1, p1), "cam1": (r2, p2)}
    for folder, s in sensors.items():
        k = _k(s)
        r, p = rect.get(folder, (np.eye(3), np.hstack([k, np.zeros((3, 1))])))
        try:
            out[folder] = CameraCalibration(frame_id=CAMERAS[folder], width=s.width, height=s.height, K=k, P=p, R=r,
                                            D=_d(s), distortion_model=s.distortion_model)
        except ContractError as err:
            raise IngestError(f"{s.path!r} gives an invalid calibration: {err}.") from err
    return out


class EurocSource:
    """Reader of EuRoC / ASL ``mav0`` folders."""

    name = "euroc"
    description = "EuRoC/ASL folder (mav0/ with cam0/data.csv, cam0/sensor.yaml, data/*.png)"

    def _mav0(self, path: Path) -> Path:
        return path / "mav0" if (path / "mav0" / "cam0").is_dir() else path

    def detect(self, path: Path) -> bool:
        return path.is_dir() and (self._mav0(path) / "cam0" / "data.csv").is_file()

    def default_sequence(self, path: Path) -> str:
        mav0 = self._mav0(path).resolve()
        return mav0.parent.name if mav0.name == "mav0" else mav0.name

    def ingest(self, path: Path, sink: Sink) -> None:
        _EurocRun(self._mav0(path), sink).run()


class _EurocRun:
    def __init__(self, mav0: Path, sink: Sink) -> None:
        self.mav0, self.sink = mav0, sink
        self.folders = [f for f in CAMERAS if (mav0 / f / "data.csv").is_file()]
        self.sensors = {f: self._sensor(f, camera=True) for f in self.folders}
        self.imu = self._sensor("imu0", camera=False) if (mav0 / "imu0" / "sensor.yaml").is_file() else None
        if (mav0 / "imu0").is_dir():
            sink.ignore("imu0", "IMU samples: the unified contract has no IMU topic yet")
        self.calibrations = calibrations(self.sensors)

    def _sensor(self, folder: str, *, camera: bool) -> SensorYaml:
        path = self.mav0 / folder / "sensor.yaml"
        text = read_text(path, "sensor description")
        self.sink.writer.add_attachment(f"{folder}/sensor.yaml", text.encode())
        return parse_sensor_yaml(text, path, camera=camera)

    def run(self) -> None:
        rows = {}
        for sid, folder in enumerate(self.folders):
            csv = self.mav0 / folder / "data.csv"
            rows[sid] = parse_csv_rows(read_text(csv, "image list"), csv, columns=1)
        events = [[Event(t, sid, i) for i, (t, _, _) in enumerate(r)] for sid, r in rows.items()]
        self.sink.start(sum(len(e) for e in events), "frames")
        repeater = StaticRepeater(self._write_static, self.sink.options.static_period_ns)
        for event in merge_events(events):
            repeater.at(event.time_ns)
            folder = self.folders[event.stream]
            t, (name,), _line = rows[event.stream][event.index]
            self._image(folder, self.mav0 / folder / "data" / name, t)
            self.sink.advance()

    def _image(self, folder: str, path: Path, t_ns: int) -> None:
        camera = CAMERAS[folder]
        png = open_png(path, self.sink, f"/{camera}/image")
        if png is None:
            return
        try:
            check_size(path, png.info, self.calibrations[folder], repr(self.sensors[folder].path))
        except IngestError:
            os.close(png.fd)
            raise
        pass_png(self.sink, png, camera=camera, log_time_ns=t_ns)

    def _write_static(self, t_ns: int) -> None:
        for folder, cal in self.calibrations.items():
            self.sink.writer.write_calibration(CAMERAS[folder], cal, t_ns)
        rig = [Transform.from_matrix(parent="body", child=CAMERAS[f], timestamp_ns=t_ns, matrix=s.t_bs)
               for f, s in self.sensors.items()]
        if self.imu is not None:
            rig.append(Transform.from_matrix(parent="body", child="imu0", timestamp_ns=t_ns, matrix=self.imu.t_bs))
        self.sink.writer.write_transforms(rig, t_ns, static=True)
