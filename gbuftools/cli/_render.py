"""The only place that writes results to stdout: text tables or one JSON document."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import click

if TYPE_CHECKING:
    from gbuftools.profiles import Profile, ProfileEntry
    from gbuftools.report import Report


def emit_json(doc: Any) -> None:
    from gbuftools.report import to_jsonable
    click.echo(json.dumps(to_jsonable(doc), indent=2, allow_nan=False))


def _fmt(v: Any, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float):
        return f"{100 * v:.2f}%" if pct else f"{v:.4f}"
    return str(v)


def _numeric(cell: str) -> bool:
    try:
        float(cell.rstrip("%"))
    except ValueError:
        return cell == "-"
    return True


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.rjust(w) if _numeric(c) else c.ljust(w) for c, w in zip(r, widths, strict=True))
            for r in rows]
    return "\n".join(out)


def profiles(entries: list[ProfileEntry]) -> None:
    rows = []
    for e in entries:
        if e.profile is None:
            rows.append([e.id, e.origin, "BROKEN", "-", e.error or ""])
            continue
        p = e.profile
        rows.append([p.id, e.origin, p.engine, p.confidence, ", ".join(p.decodable)])
    click.echo(_table(rows, ["profile", "origin", "engine", "confidence", "decodes"]))


def profile(p: Profile) -> None:
    from gbuftools.channels import CHANNELS
    click.echo(f"{p.id}: {p.description}")
    click.echo(f"  engine {p.engine} {p.engine_version}; confidence {p.confidence}")
    click.echo(f"  world axes: {p.world_axes}; depth units: {p.depth_units}")
    click.echo(f"  file: {p.path}\n  digest: {p.digest}")
    if p.camera_required:
        click.echo(f"  camera parameters: {', '.join(p.camera_required)}")
    for o in p.options.values():
        click.echo(f"  option {o.name} = {p.selected[o.name]} (choices: {', '.join(o.choices)})")
    click.echo("targets:")
    for t in p.targets.values():
        opt = " (optional)" if t.optional else ""
        click.echo(f"  {t.name}{opt}: {t.format}; files {', '.join(t.files)}")
    if p.image is not None:
        click.echo(f"final image (export): files {', '.join(p.image.files)} "
                   f"({', '.join(p.image.extensions)}); {p.image.encoding}")
    click.echo("canonical channels:")
    rows = []
    for name in CHANNELS:
        how, why = p.recovery(name)
        cited = [s for s in p.sources if name in s.channels]
        cite = "; ".join(f"[{s.confidence}] {s.ref}" for s in cited) or "-"
        rows.append([name, how, why or "-", cite])
    click.echo(_table(rows, ["channel", "recovery", "how / why", "source"]))
    click.echo("sources:")
    for s in p.sources:
        click.echo(f"  [{s.confidence}] {s.fact}\n      {s.ref}")


def ops(vocab: list[dict[str, Any]]) -> None:
    for op in vocab:
        params = ", ".join(f"{k}: {v['type']}" for k, v in op["params"].items())
        click.echo(f"{op['op']}({params})")
        click.echo(f"    {op['doc']}")
        click.echo(f"    precision: {op['precision']}")
        click.echo(f"    source: {op['source']}")


def inspect(doc: dict[str, Any]) -> None:
    click.echo(f"capture {doc['capture']}: profile {doc['profile']['id']}, {len(doc['frames'])} frame(s)")
    for f in doc["frames"]:
        missing = f" (missing: {', '.join(f['missing'])})" if f["missing"] else ""
        click.echo(f"frame {f['frame']}{missing}")
        for tname, t in f["targets"].items():
            comp = f", {t['compression']}" if t["compression"] else ""
            click.echo(f"  {tname}: {t['file']}{comp}")
            for cname, s in t["channels"].items():
                click.echo(f"    {cname:<6} {s['dtype']:<8} {'x'.join(map(str, s['shape'])):<10} "
                           f"min {_fmt(s['min'])} max {_fmt(s['max'])} nan {s['nan']} inf {s['inf']}")
        for msg in f.get("checks", []):
            click.echo(f"  check failed: {msg}")


def report(r: Report) -> None:
    from gbuftools.report import STAGES
    doc = r.to_dict()
    names = list(r.class_names[1:])
    rows = []
    s = doc["summary"]
    # Reports read back from before boundary scores existed have none: their columns are left out.
    bf = "mean_boundary_f" in s
    for f in doc["frames"]:
        rows.append([f["frame"], _fmt(f["pixel_accuracy"], True), _fmt(f["mean_iou"]),
                     *([_fmt(f["mean_boundary_f"])] if bf else []),
                     *(_fmt(f["classes"][n]["iou"]) for n in names)])
    rows.append(["TOTAL", _fmt(s["pixel_accuracy"], True), _fmt(s["mean_iou"]),
                 *([_fmt(s["mean_boundary_f"])] if bf else []),
                 *(_fmt(s["classes"][n]["iou"]) for n in names)])
    click.echo(_table(rows, ["frame", "pixel acc", "mean IoU", *(["mean bF"] if bf else []),
                             *(f"IoU {n}" for n in names)]))
    click.echo("")
    crow = [[n, str(c["id"]), _fmt(c["iou"]), _fmt(c["dice"]), _fmt(c["precision"]), _fmt(c["recall"]),
             *([_fmt(c["boundary_f"])] if bf else []), str(c["tp"]), str(c["fp"]), str(c["fn"])]
            for n, c in s["classes"].items()]
    click.echo(_table(crow, ["class", "id", "IoU", "Dice", "precision", "recall",
                             *([f"boundary F ({s['boundary_tolerance']} px)"] if bf else []), "tp", "fp", "fn"]))
    t = doc["timing"]["seconds_per_frame"]
    click.echo(f"\n{len(doc['frames'])} frame(s), {s['pixels']} pixels scored, {s['ignored_pixels']} ignored; "
               "seconds per frame: " + ", ".join(f"{stage} {_fmt(t.get(stage))}" for stage in STAGES)
               + (f"; {doc['timing']['frames_per_second']:.1f} frames/s" if doc["timing"]["frames_per_second"] else ""))
    if doc["failed_frames"]:
        click.echo(f"{len(doc['failed_frames'])} frame(s) failed and are not in the scores:")
        for f in doc["failed_frames"]:
            click.echo(f"  {f['frame']}: {f['error']}")


def bench(doc: dict[str, Any]) -> None:
    size = doc["size"]
    click.echo(f"{doc['capture']}: {doc['frames']} frame(s) of {size['width']}x{size['height']}, profile "
               f"{doc['profile']}, targets read: {', '.join(doc['targets_read'])}; median of "
               f"{doc['repeat']} pass(es)")
    rows = [[stage, f"{1000 * sec:.2f}", _fmt(doc["ratio_to_bare_read"][stage])]
            for stage, sec in doc["seconds_per_frame"].items()]
    click.echo(_table(rows, ["stage", "ms/frame", "x bare read"]))
    fps = doc["frames_per_second"]
    click.echo(f"{fps:.1f} frames/s" if fps else "no time measured")


def gates(results: list[Any]) -> None:
    """One line per gate: PASS/FAIL and what was measured against what."""
    for g in results:
        click.echo(f"{'PASS' if g.passed else 'FAIL'}  {g.kind:<10} {g.message}")


def comparison(c: Any, n_frames: int) -> None:
    rows = []
    for name, metrics in c.classes.items():
        for m, v in metrics.items():
            rows.append([name, m, _fmt(v["baseline"]), _fmt(v["candidate"]), _fmt(v["drop"])])
    click.echo(_table(rows, ["class", "metric", "baseline", "candidate", "drop"]))
    worse = [f for f in c.frames if (f["pixel_accuracy"]["drop"] or 0) > 0][:n_frames]
    if worse:
        click.echo(f"\nframes that got worse (worst {len(worse)} by pixel accuracy):")
        click.echo(_table([[f["frame"], _fmt(f["pixel_accuracy"]["baseline"], True),
                            _fmt(f["pixel_accuracy"]["candidate"], True), _fmt(f["pixel_accuracy"]["drop"], True),
                            _fmt(f["mean_iou"]["drop"])] for f in worse],
                          ["frame", "baseline acc", "candidate acc", "acc drop", "mean IoU drop"]))
    else:
        click.echo("\nno frame got worse")
    for label, names in (("only in the baseline", c.only_in_baseline), ("only in the candidate", c.only_in_candidate)):
        if names:
            click.echo(f"frames {label}: {', '.join(names[:20])}" + (" …" if len(names) > 20 else ""))
    click.echo("")
    gates(c.gates)
