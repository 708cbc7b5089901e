"""Markdown report and figures of :func:`motionbase.eval.bench.run_benchmark` results."""
from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["write_report", "summarise", "TARGETS"]

#: The accuracy targets the report compares against (never used to tune numbers).
TARGETS = {
    "same_subject_oracle_ratio": 1.2,
    "same_subject_angle_deg": 4.0,
    "unseen_subject_oracle_ratio": 1.5,
    "weizmann_walk_iou": 0.75,
}


def _fmt(v, digits: int) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _mean(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    return float(np.mean(v)) if v else float("nan")


def _median(rows, key):
    v = [r[key] for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    return float(np.median(v)) if v else float("nan")


def _pooled_median(rows, key):
    v = [x for r in rows for x in (r.get(key) or []) if x is not None and np.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def summarise(rows: list[dict]) -> dict:
    """Mean metrics per (split, method)."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["split"], r["method"])].append(r)
    out = {}
    for (split, method), rs in sorted(groups.items()):
        out[f"{split}/{method}"] = {
            "sequences": len(rs),
            **{k: _mean(rs, k) for k in ("mpjpe_mm", "pa_mpjpe_mm", "ambiguous_mpjpe_mm", "one_reading_mpjpe_mm",
                                          "phase_against_share", "angle_error_deg",
                                          "heading_error_deg", "mirror_rate", "oracle_mpjpe_mm",
                                          "oracle_ambiguous_mpjpe_mm", "oracle_angle_error_deg", "fps",
                                          "root_error_m", "path_direction_error_deg")},
            "median_heading_error_deg": _pooled_median(rs, "per_frame_heading_error_deg"),
        }
        o = out[f"{split}/{method}"]
        o["oracle_ratio"] = o["mpjpe_mm"] / o["oracle_mpjpe_mm"] if o["oracle_mpjpe_mm"] else float("nan")
        o["one_reading_oracle_ratio"] = (o["one_reading_mpjpe_mm"] / o["oracle_mpjpe_mm"] if o["oracle_mpjpe_mm"]
                                         else float("nan"))
        oa = o["oracle_ambiguous_mpjpe_mm"]
        o["ambiguous_oracle_ratio"] = o["ambiguous_mpjpe_mm"] / oa if oa and np.isfinite(oa) else float("nan")
    return out


def _target_lines(summary: dict, real: list[dict]) -> list[str]:
    lines = []
    same, unseen = summary.get("same-subject/tracker"), summary.get("unseen-subject/tracker")

    def verdict(value, target, lower=True):
        ok = value <= target if lower else value >= target
        if ok:
            return f"met ({value:.2f} vs {target})"
        return f"missed by {abs(value - target):.2f} ({value:.2f} vs {target})"

    if same:
        lines.append(f"- same-subject walks, MPJPE / oracle ≤ {TARGETS['same_subject_oracle_ratio']}: "
                     + verdict(same["oracle_ratio"], TARGETS["same_subject_oracle_ratio"]))
        lines.append(f"- same-subject walks, joint-angle error ≤ {TARGETS['same_subject_angle_deg']}°: "
                     + verdict(same["angle_error_deg"], TARGETS["same_subject_angle_deg"]))
    if unseen:
        lines.append(f"- unseen subjects, MPJPE / oracle ≤ {TARGETS['unseen_subject_oracle_ratio']}: "
                     + verdict(unseen["oracle_ratio"], TARGETS["unseen_subject_oracle_ratio"]))
    walks = [r["mean_iou"] for r in real if r["source"] == "weizmann" and "walk" in r["sequence"]]
    if walks:
        lines.append(f"- Weizmann walks, mean IoU ≥ {TARGETS['weizmann_walk_iou']}: "
                     + verdict(float(np.mean(walks)), TARGETS["weizmann_walk_iou"], lower=False))
    return lines


def write_report(results: dict, out: Path, figures: bool = True) -> Path:
    """Write ``report.md`` (and figures) for benchmark results."""
    rows, sweep, real = results["synthetic"], results["particle_sweep"], results["real"]
    summary = summarise(rows) if rows else {}
    L = [f"# Accuracy benchmark: {results['config']['name']}", "",
         f"{len(rows)} synthetic runs, {len(real)} real sequences, {results['seconds']:.0f} s in all.", ""]
    cfg = results["config"]
    L += [f"Synthetic frames: {'the person walks through the scene (root motion kept)' if cfg.get('root_motion') else 'the person treads on the spot (horizontal root motion removed)'}, "
          f"seen by a {'pinhole' if cfg.get('perspective') else 'weak-perspective'} camera; the tracker's "
          f"direction of travel {'on' if cfg.get('travel', True) else 'off'}; "
          f"{cfg.get('contour_points', 64)} contour points.", ""]
    if summary:
        L += ["## Synthetic sequences (mean over sequences, headings and builds)", "",
              "| split / method | runs | MPJPE mm | PA-MPJPE mm | one reading per clip mm | best reading per frame "
              "(oracle) mm | phase against truth | angle err ° | heading err ° | "
              "median heading err ° | mirror rate | oracle mm | MPJPE / oracle | one reading / oracle | "
              "ambiguous / oracle | root err m | path direction err ° | fps |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for k, v in summary.items():
            L.append(f"| {k} | {v['sequences']} | {v['mpjpe_mm']:.1f} | {v['pa_mpjpe_mm']:.1f} | "
                     f"{_fmt(v['one_reading_mpjpe_mm'], 1)} | {v['ambiguous_mpjpe_mm']:.1f} | "
                     f"{_fmt(100 * v['phase_against_share'], 1)} % | "
                     f"{v['angle_error_deg']:.2f} | {v['heading_error_deg']:.1f} | {v['median_heading_error_deg']:.1f} | "
                     f"{v['mirror_rate']:.2f} | {v['oracle_mpjpe_mm']:.1f} | {v['oracle_ratio']:.2f} | "
                     f"{_fmt(v['one_reading_oracle_ratio'], 2)} | {v['ambiguous_oracle_ratio']:.2f} | {_fmt(v['root_error_m'], 2)} | "
                     f"{_fmt(v['path_direction_error_deg'], 1)} | {v['fps']:.1f} |")
        L += ["", "One reading per clip: the clip's MPJPE against the truth, or against its depth mirror (the "
              "reflection through the image plane with left and right exchanged, which casts the same "
              "orthographic silhouette) throughout, whichever is lower; a flip mid-clip is not forgiven. Best "
              "reading per frame: per frame the smaller of the two, an oracle figure (it knows the truth). "
              "Phase against truth: the share of frames whose legs swing the other way from the truth's. "
              "The plain MPJPE is the headline figure."]
        L += ["", "### Targets", ""] + _target_lines(summary, real)
        L += ["", "### Every run", "", "| trial | split | heading ° | build | method | MPJPE mm | PA mm | ambiguous mm | "
              "angle ° | heading ° | median heading ° | oracle mm | moved m | root err m | path direction err ° |",
              "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            L.append(f"| {r['trial']} | {r['split']} | {r['heading_deg']:g} | {r['build']} | {r['method']} | {r['mpjpe_mm']:.1f} | "
                     f"{r['pa_mpjpe_mm']:.1f} | {r['ambiguous_mpjpe_mm']:.1f} | {r['angle_error_deg']:.2f} | "
                     f"{r['heading_error_deg']:.1f} | {_fmt(r.get('median_heading_error_deg'), 1)} | "
                     f"{r['oracle_mpjpe_mm']:.1f} | {_fmt(r.get('moved_m'), 2)} | {_fmt(r.get('root_error_m'), 2)} | "
                     f"{_fmt(r.get('path_direction_error_deg'), 1)} |")
    if sweep:
        L += ["", "## Error against particle count", "", "| method | particles | MPJPE mm | PA-MPJPE mm | ambiguous mm | angle ° | heading ° | fps |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in sweep:
            L.append(f"| {r['method']} | {r['particles']} | {r['mpjpe_mm']:.1f} | {r['pa_mpjpe_mm']:.1f} | {r['ambiguous_mpjpe_mm']:.1f} | "
                     f"{r['angle_error_deg']:.2f} | {r['heading_error_deg']:.1f} | {r['fps']:.1f} |")
    if real:
        refined = any(r.get("refined_mean_iou") is not None for r in real)
        extra = " refined IoU, placed by the fit | refined IoU, aligned |" if refined else ""
        L += ["", "## Real silhouettes (no 3D ground truth)", "", "| sequence | source | model | frames | mean IoU |"
              + extra + " mean cost | re-inits | crosses | faces that way | fps |",
              "|---|---|---|---:|---:|" + ("---:|---:|" if refined else "") + "---:|---:|---|---:|---:|"]
        for r in real:
            crossing = {1: "right", -1: "left", 0: "–"}.get(r.get("crossing"), "–")
            cols = (f" {_fmt(r.get('refined_placed_mean_iou'), 3)} | {_fmt(r.get('refined_mean_iou'), 3)} |"
                    if refined else "")
            L.append(f"| {r['sequence']} | {r['source']} | {r['model']} | {r['frames']} | {r['mean_iou']:.3f} |{cols} "
                     f"{r['mean_cost']:.2f} | {r['reinits']} | {crossing} | {_fmt(r.get('facing_travel'), 2)} | {r['fps']:.1f} |")
        L += ["", "Mean IoU: the filter's bodies aligned on the silhouettes by the similarity of their contours."
              + (" Refined: the same runs refined, placed where the fit put each frame's body, and aligned as the "
                 "filter's are." if refined else ""),
              "", "Overlays: `real_contact_sheet.png` (grey: silhouette, red: tracked model, green: skeleton)."]
    if figures:
        from motionbase.viz.plots import plot_lines

        if sweep:
            by = defaultdict(dict)
            for r in sweep:
                by[r["method"]][r["particles"]] = r["mpjpe_mm"]
            ps = sorted({r["particles"] for r in sweep})
            plot_lines(ps, {m: [d[p] for p in ps if p in d] for m, d in by.items()}, out / "error_vs_particles.png",
                       "particles", "MPJPE (mm)", "error against particle count", logx=True)
            L += ["", "![error vs particles](error_vs_particles.png)"]
        ex = results.get("examples", {}).get("sequence")
        if ex:
            T = len(ex["per_frame_mpjpe_mm"])
            plot_lines(range(T), {"tracker": ex["per_frame_mpjpe_mm"], "oracle": ex["oracle_per_frame_mpjpe_mm"]},
                       out / "error_over_time.png", "frame", "MPJPE (mm)",
                       f"{ex['trial']} at {ex['heading_deg']:g}°, build {ex['build']}")
            L += ["", "![error over time](error_over_time.png)"]
    (out / "report.md").write_text("\n".join(L) + "\n")
    return out / "report.md"
