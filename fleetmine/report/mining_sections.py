"""Report sections of a mining output: the recording, Table 1, timings, track statistics."""

from __future__ import annotations

import math
from collections import Counter

from fleetmine.report import plots
from fleetmine.report.frames import frame_strip, read_shots
from fleetmine.report.mining_data import TABLE1, RunData
from fleetmine.report.model import Section, Table

__all__ = ["EGOMOTION_NAMES", "collection_section", "mining_section", "recording_section"]

EGOMOTION_NAMES = {"tf": "/tf transforms", "gps": "/gps fixes", "vo": "stereo visual odometry",
                   "none": "none (identity poses)"}


def _sensors(data: RunData) -> str:
    sensors = (data.summary or {}).get("sensors") or {}
    if sensors:
        right = f" + {sensors['right']}" if sensors.get("right") else ""
        return f"{sensors.get('kind', '?')}: {sensors.get('camera', '?')}{right}"
    return ", ".join(data.recording.cameras) if data.recording else "unknown"


def recording_section(data: RunData, *, frames: int = 6) -> Section:
    run, rec = data.run, data.recording
    facts: list[tuple[str, str]] = [("recording id", run.name)]
    missing: list[str] = []
    figures = []
    if rec is not None:
        info = rec.info
        facts += [("file", str(rec.path)), ("source", f"{info.get('source_format', '?')}: {info.get('source_path', '?')}"),
                  ("vehicle / sequence", f"{info.get('vehicle', '?')} / {info.get('sequence', '') or '-'}"),
                  ("cameras", ", ".join(rec.cameras) or "none"),
                  ("duration", f"{rec.duration_s:.1f} s, {rec.images} images per camera"),
                  ("topics", ", ".join(sorted(rec.topics)))]
    else:
        missing.append("the recording MCAP (the sidecar's source_recording is not in reach): no source, "
                       "duration or frames")
    facts.append(("mined sensors", _sensors(data)))
    ego = ((data.summary or {}).get("sensors") or {}).get("egomotion")
    if ego:
        facts.append(("pose source", EGOMOTION_NAMES.get(ego, ego)))
    elif data.summary is None:
        missing.append(f"{run.recording}.mining.json: the pose source and timings")
    if rec is not None and run.sidecar is not None:
        camera = ((data.summary or {}).get("sensors") or {}).get("camera")
        figures = frame_strip(read_shots(rec.path, run.sidecar, camera=camera, count=frames))
    elif run.sidecar is None:
        missing.append(f"{run.recording}.tracks.mcap: the frames with tracks drawn")
    return Section(id=f"recording-{run.slug}", title=f"Recording {run.name}", facts=tuple(facts),
                   figures=tuple(figures), missing=tuple(missing),
                   intro="Frames spread over the drive, each the busiest of its stretch; outlines, labels and "
                         "colours as the sidecar's /<cam>/tracks channel draws them in Foxglove." if figures else "")


def table1(stats: dict[str, int], caption: str = "mining statistics (the paper's Table 1)") -> Table:
    per = stats["proposals"] / stats["tracks"] if stats.get("tracks") else 0.0
    return Table(caption=caption, header=(*TABLE1, "proposals / track"),
                 rows=(tuple(str(stats[k]) for k in TABLE1) + (f"{per:.1f}",),))


def timing_table(summary: dict) -> Table | None:
    seconds = summary.get("seconds") or {}
    cpu = summary.get("cpu_seconds") or {}
    frames = int((summary.get("statistics") or {}).get("frames", 0))
    if not seconds or frames <= 0:
        return None
    rows = []
    for name, value in seconds.items():
        fps = f"{frames / value:.1f}" if value > 0 else "-"
        rows.append((name, f"{value:.2f}", f"{1000 * value / frames:.1f}", fps,
                     f"{1000 * cpu[name] / frames:.1f}" if name in cpu else ""))
    return Table(caption=f"time per stage over {frames} frames (wall; CPU = the mining process)",
                 header=("stage", "seconds", "ms / frame", "frames / s", "CPU ms / frame"), rows=tuple(rows))


def _track_figures(data: RunData) -> list:
    tracks = data.tracks
    known = [t for t in tracks if t.known]
    unknown = [t for t in tracks if not t.known]
    top = max((t.length for t in tracks), default=1)
    bins = list(range(0, top + 6, max(1, (top + 5) // 15)))
    figures = [plots.histogram([], bins=bins, caption="track length (frames), known and unknown", xlabel="frames",
                               groups={"known": [t.length for t in known], "unknown": [t.length for t in unknown]})]
    classes = Counter(t.label for t in tracks).most_common(12)
    figures.append(plots.bars([k for k, _ in classes], [v for _, v in classes], caption="tracks per class",
                              ylabel="tracks", colors=[plots.UNKNOWN_COLOR if k == "unknown" else plots.KNOWN_COLOR
                                                       for k, _ in classes]))
    with_dist = [t for t in tracks if math.isfinite(t.distance_m)]
    if with_dist:
        far = max(t.distance_m for t in with_dist)
        step = 5.0 if far <= 80 else 10.0
        bins_d = [step * k for k in range(int(far // step) + 2)]
        figures.append(plots.histogram([], bins=bins_d, caption="distance to the camera (median per track)",
                                       xlabel="metres", groups={"known": [t.distance_m for t in with_dist if t.known],
                                                                "unknown": [t.distance_m for t in with_dist
                                                                            if not t.known]}))
    return figures


def mining_section(data: RunData) -> Section:
    run = data.run
    tables, missing, facts = [], [], []
    notes: list[str] = list(data.problems)
    if data.statistics is not None:
        tables.append(table1(data.statistics))
    else:
        missing.append("the Table 1 counts (no collection statistics and no mining summary)")
    timing = timing_table(data.summary) if data.summary else None
    if timing is not None:
        tables.append(timing)
        fps = data.summary.get("frames_per_second") if data.summary else None
        if fps:
            facts.append(("overall", f"{fps:.2f} frames/s"))
        if data.summary and data.summary.get("overlapped"):
            notes.append("The front end's geometry ran in a background thread beside the other stages: each stage's "
                         "wall seconds are those of its thread, so they add up to more than the total.")
    else:
        missing.append(f"{run.recording}.mining.json: the per-stage times (older mining outputs lack it)")
    figures = []
    if data.tracks:
        n_known = sum(t.known for t in data.tracks)
        facts += [("tracks", f"{len(data.tracks)}: {n_known} known, {len(data.tracks) - n_known} unknown"),
                  ("tracks read from", data.tracks_source)]
        figures = _track_figures(data)
    elif run.collection is None and run.sidecar is None:
        missing.append("the collection and the sidecar: no track statistics")
    else:
        facts.append(("tracks", "0"))
    return Section(id=f"mining-{run.slug}", title=f"Mining {run.name}", facts=tuple(facts),
                   tables=tuple(tables), figures=tuple(figures), missing=tuple(missing), notes=tuple(notes))


def collection_section(root, statistics) -> Section:
    """All recordings of a collection with a total row (the KTC-style statistics table)."""
    rows = statistics.to_pylist()
    return Section(id="collection", title="Track collection", facts=(("folder", str(root)),),
                   tables=(Table(caption="collection statistics (one row per recording)", header=("recording", *TABLE1),
                                 rows=tuple((str(r["recording"]), *(str(r[k]) for k in TABLE1)) for r in rows)),))
