"""Discovery on tracks mined from the real recordings in ../shared/data/real (no labels: galleries).

    .venv/bin/python benchmarks/discovery_real.py --real ../shared/data/real --min-size 3

Two real stereo videos are ingested and mined into one collection, one recording id each:
KITTI odometry sequence 02 (20 colour stereo pairs, put in a KITTI Raw tree with the sequence's
rectified P2 / P3) and EuRoC MH_01 (40 grey stereo pairs, indoor machine hall). Then
``discover`` (packaged triplet-small embedder, UMAP + leaf HDBSCAN, ``--min-size`` as given: the
real samples give only tens of tracks) clusters all tracks together and writes galleries/ and
discovery.json to --out. Nothing of the real data is copied into the repository.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fleetmine.discovery.pipeline import DiscoverConfig, discover


def _seq02_drive(real: Path, base: Path) -> Path:
    """A KITTI Raw tree (image_02 / image_03, calib_cam_to_cam.txt) around KITTI odometry seq 02."""
    seq = real / "kitti_odometry_color_seq02_20f" / "sequences" / "02"
    calib = dict(line.split(":", 1) for line in (seq / "calib.txt").read_text().splitlines() if ":" in line)
    day = base / "2011_10_03"
    drive = day / "2011_10_03_drive_0034_sync"
    times = [float(t) for t in (seq / "times.txt").read_text().split()[:20]]
    stamps = "".join(f"2011-10-03 12:00:{s:012.9f}\n" for s in times)
    for cam, src in (("image_02", "image_2"), ("image_03", "image_3")):
        (drive / cam / "data").mkdir(parents=True, exist_ok=True)
        for i in range(20):
            link = drive / cam / "data" / f"{i:010d}.png"
            if not link.exists():
                link.symlink_to(seq / src / f"{i:06d}.png")
        (drive / cam / "timestamps.txt").write_text(stamps)
    lines = ["calib_time: KITTI odometry sequence 02 calib.txt (P2, P3)"]
    for cam, p in (("02", "P2"), ("03", "P3")):
        lines += [f"S_rect_{cam}: 1.241000e+03 3.760000e+02", f"R_rect_{cam}: 1 0 0 0 1 0 0 0 1",
                  f"P_rect_{cam}:{calib[p]}"]
    (day / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    return drive


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--real", type=Path, default=Path("../shared/data/real"))
    p.add_argument("--work", type=Path, default=Path(__file__).resolve().parent / ".cache" / "discovery-real")
    p.add_argument("--out", type=Path, default=Path("out/discovery-real"))
    p.add_argument("--min-size", type=int, default=3)
    args = p.parse_args()
    from fleetmine.ingest import ingest_path
    from fleetmine.mining import mine_recording

    args.work.mkdir(parents=True, exist_ok=True)
    sources = {"kitti_odometry_02": _seq02_drive(args.real, args.work / "kitti"),
               "euroc_mh01": args.real / "euroc_mh01_stereo"}
    mined = args.work / "mined"
    for rec, src in sources.items():
        mcap = args.work / f"{rec}.mcap"
        if not mcap.is_file():
            ingest_path(src, mcap)
        if not (mined / "collection" / "tracks" / f"recording={rec}").is_dir():
            (mined / f"{rec}.tracks.mcap").unlink(missing_ok=True)
            r = mine_recording(mcap, mined, recording=rec)
            print(f"{rec}: {r.statistics.frames} frames, {r.statistics.tracks} tracks "
                  f"({r.statistics.known} known / {r.statistics.unknown} unknown)", flush=True)
    result = discover(mined / "collection", DiscoverConfig(min_cluster_size=args.min_size, min_samples=args.min_size,
                                                           out=args.out, recluster=True))
    c = result.clustering
    print(f"{len(c.labels)} tracks -> {c.n_clusters} clusters, {c.noise} noise ({c.method})")
    for cid in sorted(set(c.labels.tolist())):
        members = c.labels == cid
        recs = {r: int((result.recordings[members] == r).sum()) for r in sorted(set(result.recordings[members]))}
        labels = sorted(set(result.labels_gt[members].tolist()))
        print(f"  cluster {cid}: {int(members.sum())} tracks, recordings {recs}, mining labels {labels}")
    print(json.dumps({"summary": str(result.summary)}))


if __name__ == "__main__":
    main()
