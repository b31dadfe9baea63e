"""The demo's report: the steps table, the headline bullets and ``DIR/index.html``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import fluorotrack
from fluorotrack.pipeline.demo_steps import BUDGET_S, TRIALS, DemoRun, command_available


def _accuracy_note(role: str, d: dict[str, Any]) -> str:
    """``t +- sd mm, r +- sd deg (paper ...)`` for an evaluation summary."""
    from fluorotrack.evaluation.tables import PAPER_SUMMARY

    table, group = {"static": (1, "articulated"), "single": (1, "unarticulated"),
                    "dynamic": (2, "articulated")}[role]
    paper = PAPER_SUMMARY[table][group]
    note = (f"{d['translation_mean_mm']:.2f} +- {d.get('translation_sd_mm') or 0.0:.2f} mm, "
            f"{d.get('rotation_mean_deg') or 0.0:.2f} +- {d.get('rotation_sd_deg') or 0.0:.2f} "
            f"deg (paper {group}: {paper['translation_mm'][0]:.2f} +- "
            f"{paper['translation_mm'][1]:.2f} mm, {paper['rotation_deg'][0]:.2f} +- "
            f"{paper['rotation_deg'][1]:.2f} deg)")
    if d.get("missing"):
        note += f", {d['missing']} missing"
    return note


def timing_rows(run: DemoRun) -> list[tuple[str, str, str, str, str]]:
    """Rows (step, status, wall seconds, CPU seconds, note) of the demo's timing table."""
    rows = []
    for name, o in run.outcomes.items():
        note = o.message
        if name.startswith(("register-", "track-")) and "median_s_per_frame" in o.data:
            note = (f"{o.data['median_s_per_frame']:.2f} s/frame (median of "
                    f"{int(o.data.get('frames', 0))})")
            if "evaluations_per_s" in o.data:
                note += f", {o.data['evaluations_per_s']:.0f} evaluations/s"
        elif name.startswith("simulate-") and "seconds_per_frame" in o.data:
            note = f"{o.data['seconds_per_frame']:.2f} s per frame pair"
        elif name == "fetch" and o.data.get("ct"):
            note = f"cached in {Path(o.data['ct']).parent}"
        elif name == "calibrate" and o.data.get("bead_error_mean_mm") is not None:
            note = (f"bead error {o.data['bead_error_mean_mm']:.3f} +- "
                    f"{o.data.get('bead_error_sd_mm') or 0.0:.3f} mm")
        elif name.startswith("evaluate-") and o.data.get("translation_mean_mm") is not None:
            note = _accuracy_note(name[len("evaluate-"):], o.data)
        elif name.startswith("cameras-") and o.data.get("camera_difference_px"):
            diff = o.data["camera_difference_px"]
            note = "calibrated vs true P: " + ", ".join(f"{c} {v:.3f} px" for c, v in
                                                        diff.items())
        rows.append((name, o.status, f"{o.seconds:.1f}", f"{o.cpu_seconds:.1f}", note))
    return rows


def summary_lines(run: DemoRun) -> list[str]:
    """Markdown bullets of the headline figures: accuracy vs the paper, speed, gaps."""
    o = run.outcomes
    lines = []
    labels = {"static": "static (spine4-static, registered)",
              "single": "unarticulated L1 (single-L1, registered)",
              "dynamic": "dynamic (spine4-dynamic, tracked)"}
    for role, label in labels.items():
        ev = o.get(f"evaluate-{role}")
        if ev is not None and ev.ok and ev.data.get("translation_mean_mm") is not None:
            lines.append(f"- Accuracy, {label}: {_accuracy_note(role, ev.data)}")
    cal = o.get("calibrate")
    if cal is not None and cal.ok and cal.data.get("bead_error_mean_mm") is not None:
        lines.append(f"- Calibration: bead reconstruction error "
                     f"{cal.data['bead_error_mean_mm']:.3f} +- "
                     f"{cal.data.get('bead_error_sd_mm') or 0.0:.3f} mm (paper 0.076 +- "
                     "0.058 mm)")
    for name, label in (("register-static", "registration, 4 vertebrae"),
                        ("register-single", "registration, L1 alone"),
                        ("track-dynamic", "tracking, 4 vertebrae")):
        st = o.get(name)
        if st is not None and st.ok and "median_s_per_frame" in st.data:
            extra = (f", {st.data['evaluations_per_s']:.0f} objective evaluations/s"
                     if "evaluations_per_s" in st.data else "")
            lines.append(f"- Speed, {label}: {st.data['median_s_per_frame']:.2f} s per frame "
                         f"(median of {int(st.data.get('frames', 0))}){extra}")
    sims = [x.data["seconds_per_frame"] for n, x in o.items()
            if n.startswith("simulate-") and x.ok and x.data.get("seconds_per_frame")]
    if sims:
        lines.append(f"- Simulator: {max(sims):.2f} s per frame pair (slowest trial)")
    gaps = [f"{n} ({x.status}: {x.message})" for n, x in o.items() if not x.ok]
    if gaps:
        lines.append("- Not done: " + "; ".join(gaps))
    return lines


def write_demo_index(run: DemoRun) -> Path:
    """Write ``DIR/index.html``: settings, timings, tables, pictures, links to the reports."""
    from fluorotrack.report.html import (
        Page,
        Section,
        figures_html,
        links_html,
        markdown_to_html,
        write_index,
    )

    out = run.out_dir
    total = sum(o.seconds for o in run.outcomes.values())
    cpu = sum(o.cpu_seconds for o in run.outcomes.values())
    page = Page(
        title="fluorotrack demo: spine T11-L2 from simulated biplanar fluoroscopy of a real CT",
        intro=[
            ("output", str(out)),
            ("settings", run.settings.describe()),
            ("fluorotrack", fluorotrack.__version__),
            ("cameras", "calibrated by `fluorotrack calibrate` from the calibration images"
             if command_available("calibrate") else "the simulator's true cameras "
             "(`fluorotrack calibrate` is not available in this version)"),
            ("time of the steps", f"{total:.0f} s wall, {cpu:.0f} s CPU (this run "
                                  f"{run.seconds:.0f} s; budget {BUDGET_S // 60} min on 2 "
                                  "cores)"),
        ],
    )
    summary = summary_lines(run)
    if summary:
        page.sections.append(Section("Summary", markdown_to_html("\n".join(summary) + "\n")))
    figs = []
    overlays = sorted((out / "reports" / TRIALS["dynamic"] / "overlays").glob("*.png"))
    if overlays:
        figs.append((overlays[0], f"registered contours over both views, {TRIALS['dynamic']} "
                                  f"{overlays[0].stem.replace('_', ' ')}"))
    plots = out / "reports" / TRIALS["dynamic"] / "plots"
    for png in sorted(plots.glob("joint_*.png")):
        figs.append((png, f"{png.stem[6:]} joint angles ({TRIALS['dynamic']}, with truth)"))
    if figs:
        page.sections.append(Section("Overlays and joint angles", figures_html(out, figs)))
    reports = []
    for role in ("dynamic", "static"):
        o = run.outcomes.get(f"report-{role}")
        index = out / "reports" / TRIALS[role] / "index.html"
        if o is not None and o.ok and index.is_file():
            reports.append((index, f"full report of {TRIALS[role]}: joint angles, overlays of "
                                   "every frame, scores, exports (CSV, .tra, C3D, .mot)"))
    if reports:
        page.sections.append(Section("Reports", links_html(out, reports)))
    titles = {"static": "Static trial (spine4-static) vs the paper's Table 1",
              "single": "Unarticulated L1 (single-L1) vs the paper's Table 1",
              "dynamic": "Dynamic trial (spine4-dynamic) vs the paper's Table 2"}
    for role, md in run.tables.items():
        page.sections.append(Section(titles[role], markdown_to_html(md)))
    previews = [(out / "trials" / p / "preview.png", f"{p}: frame 0 with truth outlines")
                for p in TRIALS.values() if (out / "trials" / p / "preview.png").is_file()]
    if (out / "meshes" / "meshes.png").is_file():
        previews.insert(0, (out / "meshes" / "meshes.png", "bone models from the CT"))
    if previews:
        page.sections.append(Section("Bone models and simulated images",
                                     figures_html(out, previews, thumbs=True)))
    grid = ["| step | status | wall s | CPU s | note |", "|---|---|---|---|---|"]
    grid += [f"| {a} | {b} | {c} | {d} | {e.replace('|', '/')} |"
             for a, b, c, d, e in timing_rows(run)]
    page.sections.append(Section("Steps", markdown_to_html("\n".join(grid) + "\n")))
    files = [(p, d) for p, d in (
        (out / "steps.json", "finished steps, keys and timings"),
        (out / "demo.json", "summary of this run"),
        (out / "calibration", "calibration output"),
        (out / "meshes", "bone meshes and anatomical frames"),
    ) if p.exists()]
    page.sections.append(Section("Files", links_html(out, files)))
    return write_index(out / "index.html", page)
