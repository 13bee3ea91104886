"""Discovery and adaptation sections, read from the stages' JSON summaries (formats: README, report).

``discovery.json`` / ``adaptation.json`` carry ``"fleetmine"`` and ``"version"``; every other key is
optional and unknown keys are ignored. Image paths inside are relative to the JSON's folder.
"""

from __future__ import annotations

import math
from pathlib import Path

from fleetmine.report import plots
from fleetmine.report.mining_data import read_summary
from fleetmine.report.model import Figure, Section, Table, data_uri

__all__ = ["adaptation_section", "discovery_section", "embed_file"]

_MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".svg": "image/svg+xml",
         ".webp": "image/webp", ".gif": "image/gif"}


def embed_file(base: Path, name: object, caption: str, missing: list[str], *, wide: bool = False) -> Figure | None:
    """The image file ``base / name`` as an embedded figure; a missing or unknown file goes to ``missing``."""
    if not isinstance(name, str) or not name:
        return None
    path = Path(name) if Path(name).is_absolute() else base / name
    mime = _MIME.get(path.suffix.lower())
    if mime is None or not path.is_file():
        missing.append(f"{name} ({caption}): {'not an image type' if mime is None else 'file not found'}")
        return None
    return Figure(caption=caption, src=data_uri(path.read_bytes(), mime), alt=caption, wide=wide)


def _fmt(value: object, digits: int = 3) -> str:
    if isinstance(value, bool) or value is None:
        return "-" if value is None else str(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.{digits}f}"
    return str(value)


def _cluster_table(data: dict) -> Table | None:
    sizes = data.get("cluster_sizes") or {}
    if not isinstance(sizes, dict) or not sizes:
        return None
    labels = data.get("cluster_labels") or {}
    rows = []
    for cid, size in sorted(sizes.items(), key=lambda kv: -int(kv[1])):
        lab = labels.get(str(cid)) or {}
        rows.append((str(cid), str(size), str(lab.get("label", "-")), _fmt(lab.get("share"), 2)))
    return Table(caption="clusters by size (majority ground-truth class where known)",
                 header=("cluster", "tracks", "majority class", "share"), rows=tuple(rows))


def _evaluation(data: dict) -> tuple[Table | None, Figure | None]:
    rows = [r for r in data.get("evaluation") or [] if isinstance(r, dict)]
    if not rows:
        return None, None
    keys = ("method", "subset", "outlier_fraction", "ami", "homogeneity", "completeness")
    table = Table(caption="clustering quality vs the allowed outlier fraction", header=keys,
                  rows=tuple(tuple(_fmt(r.get(k)) for k in keys) for r in rows))
    series = {}
    for r in rows:
        if not isinstance(r.get("outlier_fraction"), int | float):
            continue
        for metric in ("ami", "homogeneity"):
            if isinstance(r.get(metric), int | float):
                name = f"{r.get('method', '?')} {metric}" + (f" ({r['subset']})" if r.get("subset", "all") != "all" else "")
                xs, ys = series.setdefault(name, ([], []))
                xs.append(float(r["outlier_fraction"]))
                ys.append(float(r[metric]))
    figure = plots.lines({k: tuple(zip(*sorted(zip(*v)))) for k, v in series.items()},  # type: ignore[misc]
                         caption="AMI and homogeneity vs outlier fraction", xlabel="allowed outlier fraction",
                         ylabel="score", ylim=(0.0, 1.05)) if series else None
    return table, figure


def discovery_section(path: Path) -> Section:
    data = read_summary(path)
    base, missing = path.parent, []
    facts = [(k.replace("_", " "), _fmt(data[k])) for k in ("collection", "embedder", "method", "min_cluster_size",
                                                           "min_samples", "tracks", "clusters", "noise", "outlier_share")
             if k in data]
    tables, figures = [], []
    if (clusters := _cluster_table(data)) is not None:
        tables.append(clusters)
        sizes = sorted(((str(k), int(v)) for k, v in data["cluster_sizes"].items()), key=lambda kv: -kv[1])[:25]
        figures.append(plots.bars([k for k, _ in sizes], [v for _, v in sizes], caption="cluster sizes",
                                  ylabel="tracks"))
    table, plot = _evaluation(data)
    tables += [table] if table else []
    given = embed_file(base, data.get("evaluation_plot"), "clustering evaluation (discovery's own plot)", missing)
    figures += [f for f in (plot or given,) if f]
    if (emap := embed_file(base, data.get("embedding_map"), "2-D map of the track embeddings, coloured by cluster",
                           missing)):
        figures.append(emap)
    galleries = []
    labels = data.get("cluster_labels") or {}
    for cid, name in sorted((data.get("galleries") or {}).items(), key=lambda kv: str(kv[0])):
        size = (data.get("cluster_sizes") or {}).get(str(cid))
        label = (labels.get(str(cid)) or {}).get("label")
        caption = f"cluster {cid}" + (f" · {size} tracks" if size is not None else "") + (f" · mostly {label}" if label else "")
        if (fig := embed_file(base, name, caption, missing, wide=True)):
            galleries.append(fig)
    if not galleries:
        missing.append("cluster galleries")
    return Section(id="discovery", title="Discovery: object categories from track clusters", facts=tuple(facts),
                   tables=tuple(tables), figures=tuple(figures), missing=tuple(missing),
                   subsections=(Section(id="galleries", title="Cluster galleries", figures=tuple(galleries),
                                        intro="One row of crops per cluster, as in the paper's figures."),)
                   if galleries else ())


def _curves(data: dict) -> dict[str, list[dict]]:
    setups = data.get("setups") or {}
    return {name: [p for p in (s.get("curve") or []) if isinstance(p, dict) and "step" in p]
            for name, s in setups.items() if isinstance(s, dict)}


def adaptation_section(path: Path) -> Section:
    data = read_summary(path)
    base, missing = path.parent, []
    curves = _curves(data)
    classes = [str(c) for c in data.get("classes") or []] or sorted(
        {k for pts in curves.values() for p in pts for k in (p.get("ap") or {})})
    facts = [("classes", ", ".join(classes) or "-"),
             ("IoU thresholds", ", ".join(f"{k} {v}" for k, v in (data.get("iou") or {}).items()) or "-")]
    if isinstance(data.get("seconds"), int | float):
        facts.append(("time", f"{data['seconds']:.1f} s"))
    setups = data.get("setups") or {}
    rows = []
    for name, pts in curves.items():
        if pts:
            first, last = pts[0], pts[-1]
            rows.append((name, str((setups[name] or {}).get("description", "")), str(last["step"]),
                         *(f"{_fmt((first.get('ap') or {}).get(c), 3)} → {_fmt((last.get('ap') or {}).get(c), 3)}"
                           for c in classes), f"{_fmt(first.get('map'))} → {_fmt(last.get('map'))}"))
    tables = (Table(caption="AP per class: first → last evaluated step", header=("setup", "description", "steps",
                                                                                *classes, "mAP"),
                    rows=tuple(rows), numeric=False),) if rows else ()
    figures = []
    for metric in [*classes, "mAP"]:
        series = {}
        for name, pts in curves.items():
            ys = [(p.get("map") if metric == "mAP" else (p.get("ap") or {}).get(metric)) for p in pts]
            if any(isinstance(y, int | float) for y in ys):
                series[name] = ([p["step"] for p in pts], [float(y) if isinstance(y, int | float) else math.nan
                                                           for y in ys])
        if series:
            figures.append(plots.lines(series, caption=f"{metric}: AP vs update steps", xlabel="update step",
                                       ylabel="AP", ylim=(0.0, 1.0)))
    if not figures:
        given = embed_file(base, data.get("plot"), "AP vs update steps (adaptation's own plot)", missing)
        figures += [given] if given else []
        missing.append("AP curves (no setups with a curve)")
    return Section(id="adaptation", title="Adaptation: detector AP vs update steps", facts=tuple(facts),
                   tables=tables, figures=tuple(figures), missing=tuple(missing))
