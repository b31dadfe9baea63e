"""Error tables in the layout of the paper (Markdown, CSV) and the paper's own figures.

The layout follows Ito et al. (2015), Tables 1 and 2: one column per bone, articulated bones
first, one row per error component with ``mean (SD)`` of the absolute errors, then the pooled
translation and rotation means +- SD per group, the worst frame and the missing/failed count.

References
----------
K. Ito, K. Hosoda, M. Shimizu, S. Ikemoto, S. Kume, T. Nagura, N. Imanishi, S. Aiso,
M. Jinzaki, N. Ogihara, "Direct assessment of 3D foot bone kinematics using biplanar X-ray
fluoroscopy and an automatic model registration method", Journal of Foot and Ankle Research
8:21 (2015), doi:10.1186/s13047-015-0079-4.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from typing import Any

from fluorotrack.evaluation.errors import AXES

#: Symbols of the error components as printed in the paper's tables.
AXIS_LABELS: dict[str, str] = {
    "dx": "dx (mm)",
    "dy": "dy (mm)",
    "dz": "dz (mm)",
    "theta": "θ (deg)",
    "phi": "φ (deg)",
    "psi": "ψ (deg)",
}

#: Ito et al. (2015), Table 1 (static evaluation): mean (SD) of the absolute errors.
#: ``{group: {bone: {axis: (mean, sd)}}}``, mm and degrees.
PAPER_TABLE_1: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "articulated": {
        "calcaneus": {
            "dx": (0.28, 0.12), "dy": (0.17, 0.10), "dz": (0.22, 0.10),
            "theta": (0.17, 0.08), "phi": (0.20, 0.20), "psi": (0.18, 0.12),
        },
        "talus": {
            "dx": (0.14, 0.06), "dy": (0.24, 0.18), "dz": (0.21, 0.13),
            "theta": (0.16, 0.07), "phi": (0.21, 0.23), "psi": (0.29, 0.22),
        },
        "cuboid": {
            "dx": (0.40, 0.20), "dy": (0.19, 0.09), "dz": (0.30, 0.19),
            "theta": (0.22, 0.11), "phi": (0.19, 0.21), "psi": (0.39, 0.27),
        },
        "navicular": {
            "dx": (0.39, 0.33), "dy": (0.37, 0.21), "dz": (0.33, 0.15),
            "theta": (0.29, 0.20), "phi": (0.23, 0.16), "psi": (0.31, 0.15),
        },
    },
    "unarticulated": {
        "calcaneus": {
            "dx": (0.11, 0.08), "dy": (0.17, 0.07), "dz": (0.09, 0.07),
            "theta": (0.08, 0.07), "phi": (0.16, 0.13), "psi": (0.15, 0.14),
        },
        "talus": {
            "dx": (0.15, 0.05), "dy": (0.20, 0.19), "dz": (0.16, 0.08),
            "theta": (0.15, 0.09), "phi": (0.20, 0.12), "psi": (0.13, 0.11),
        },
    },
}  # fmt: skip

#: Ito et al. (2015), Table 2 (dynamic evaluation), same layout as :data:`PAPER_TABLE_1`.
PAPER_TABLE_2: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    "articulated": {
        "calcaneus": {
            "dx": (0.17, 0.16), "dy": (0.40, 0.22), "dz": (0.34, 0.24),
            "theta": (0.33, 0.28), "phi": (0.40, 0.30), "psi": (0.25, 0.21),
        },
        "talus": {
            "dx": (0.46, 0.25), "dy": (0.23, 0.08), "dz": (0.38, 0.10),
            "theta": (0.45, 0.29), "phi": (0.46, 0.28), "psi": (0.41, 0.31),
        },
        "cuboid": {
            "dx": (0.51, 0.22), "dy": (0.40, 0.22), "dz": (0.32, 0.17),
            "theta": (0.29, 0.19), "phi": (0.46, 0.40), "psi": (0.43, 0.29),
        },
        "navicular": {
            "dx": (0.28, 0.17), "dy": (0.62, 0.23), "dz": (0.22, 0.13),
            "theta": (0.56, 0.29), "phi": (0.56, 0.38), "psi": (0.37, 0.23),
        },
    },
    "unarticulated": {
        "calcaneus": {
            "dx": (0.14, 0.06), "dy": (0.42, 0.13), "dz": (0.17, 0.08),
            "theta": (0.29, 0.17), "phi": (0.25, 0.26), "psi": (0.24, 0.14),
        },
        "talus": {
            "dx": (0.20, 0.11), "dy": (0.18, 0.08), "dz": (0.23, 0.06),
            "theta": (0.36, 0.28), "phi": (0.28, 0.16), "psi": (0.28, 0.17),
        },
    },
}  # fmt: skip

#: Pooled mean +- SD of the paper (Results section), per table and group:
#: ``{table: {group: {"translation_mm": (mean, sd), "rotation_deg": (mean, sd)}}}``.
PAPER_SUMMARY: dict[int, dict[str, dict[str, tuple[float, float]]]] = {
    1: {
        "articulated": {"translation_mm": (0.27, 0.19), "rotation_deg": (0.24, 0.19)},
        "unarticulated": {"translation_mm": (0.15, 0.12), "rotation_deg": (0.14, 0.13)},
    },
    2: {
        "articulated": {"translation_mm": (0.36, 0.19), "rotation_deg": (0.42, 0.30)},
        "unarticulated": {"translation_mm": (0.22, 0.13), "rotation_deg": (0.28, 0.21)},
    },
}

#: Captions of the paper's tables.
PAPER_CAPTIONS: dict[int, str] = {
    1: "Ito et al. (2015), Table 1: static evaluation (dry tarsal bones, five placements)",
    2: "Ito et al. (2015), Table 2: dynamic evaluation (tarsal bones moved by hand)",
}

_PAPER_TABLES = {1: PAPER_TABLE_1, 2: PAPER_TABLE_2}


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.{digits}f}"


def _mean_sd_cell(mean: float, sd: float, digits: int = 2) -> str:
    if math.isnan(mean):
        return "–"
    return f"{_fmt(mean, digits)} ({_fmt(sd, digits)})"


def _pm(mean: float, sd: float, unit: str, digits: int = 2) -> str:
    if math.isnan(mean):
        return "–"
    return f"{_fmt(mean, digits)} ± {_fmt(sd, digits)} {unit}"


def _ordered_bones(summary: Mapping[str, Any]) -> tuple[list[str], list[str]]:
    bones = summary["bones"]
    art = [b for b, e in bones.items() if e["articulated"]]
    unart = [b for b, e in bones.items() if not e["articulated"]]
    return art, unart


def _markdown_grid(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _bone_grid(
    columns: list[tuple[str, Mapping[str, tuple[float, float]]]], digits: int = 2
) -> str:
    """Markdown grid: one row per error component, one ``mean (SD)`` column per entry."""
    header = ["error"] + [name for name, _ in columns]
    rows = []
    for axis, _unit in AXES:
        rows.append(
            [AXIS_LABELS[axis]]
            + [_mean_sd_cell(*stats[axis], digits=digits) for _, stats in columns]
        )
    return _markdown_grid(header, rows)


def _stats_by_axis(entry: Mapping[str, Any]) -> dict[str, tuple[float, float]]:
    return {
        axis: (entry[f"{axis}_mean_{unit}"], entry[f"{axis}_sd_{unit}"]) for axis, unit in AXES
    }


def errors_markdown(summary: Mapping[str, Any], *, title: str = "Registration errors") -> str:
    """Render a summary (:func:`~fluorotrack.evaluation.errors.summarize_errors`) as Markdown.

    Parameters
    ----------
    summary : dict
        The summary.
    title : str
        Heading of the section.

    Returns
    -------
    str
        A Markdown section: the per-bone table of mean (SD) absolute errors (articulated
        bones first), the pooled statistics per group and overall, the worst frames and the
        count of missing and failed frames.
    """
    art, unart = _ordered_bones(summary)
    bones = summary["bones"]
    columns = [(f"{b} (articulated)", b) for b in art]
    columns += [(f"{b} (unarticulated)", b) for b in unart]
    grid = _bone_grid([(label, _stats_by_axis(bones[b])) for label, b in columns])
    lines = [
        f"## {title}",
        "",
        "Mean (SD) of the absolute errors; translation of the bone origin in its true "
        "anatomical axes, rotation as y-x-z Euler angles of R_true^T R_est.",
        "",
        grid,
        "",
    ]
    for group in ("articulated", "unarticulated"):
        entry = summary["groups"].get(group)
        if entry is None:
            continue
        lines.append(
            f"- {group.capitalize()} bones ({', '.join(entry['bones'])}): translation "
            f"{_pm(entry['translation_mean_mm'], entry['translation_sd_mm'], 'mm')}, rotation "
            f"{_pm(entry['rotation_mean_deg'], entry['rotation_sd_deg'], 'deg')}"
        )
    lines.append(
        f"- All bones: translation "
        f"{_pm(summary['translation_mean_mm'], summary['translation_sd_mm'], 'mm')}, rotation "
        f"{_pm(summary['rotation_mean_deg'], summary['rotation_sd_deg'], 'deg')} "
        f"({summary['n']} bone-frames)"
    )
    if summary["worst_mm_frame"] is not None:
        lines.append(
            f"- Worst frame: {_fmt(summary['worst_mm'])} mm (frame {summary['worst_mm_frame']}, "
            f"{summary['worst_mm_bone']}); {_fmt(summary['worst_deg'])} deg "
            f"(frame {summary['worst_deg_frame']}, {summary['worst_deg_bone']})"
        )
    lines.append(
        f"- Truth frames with no result: {summary['missing']}; failed frames: "
        f"{summary['failed']}"
    )
    for bone, entry in bones.items():
        if entry["missing"] or entry["failed"]:
            lines.append(
                f"  - {bone}: missing {entry['missing_frames']}, failed {entry['failed_frames']}"
            )
    return "\n".join(lines) + "\n"


#: Columns of :func:`errors_csv`, after ``bone`` and ``group``.
CSV_COLUMNS: tuple[str, ...] = (
    ("n",)
    + tuple(f"{axis}_{stat}_{unit}" for axis, unit in AXES for stat in ("mean", "sd"))
    + (
        "translation_mean_mm",
        "translation_sd_mm",
        "rotation_mean_deg",
        "rotation_sd_deg",
        "worst_mm",
        "worst_mm_frame",
        "worst_deg",
        "worst_deg_frame",
        "missing",
        "failed",
    )
)


def errors_csv(summary: Mapping[str, Any]) -> str:
    """Render a summary as CSV text: one row per bone, per group and for all bones.

    Columns are ``bone, group`` then :data:`CSV_COLUMNS`; group rows have the bone
    ``articulated``/``unarticulated`` and all-bone row the bone ``all``. Missing statistics
    are empty cells.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(("bone", "group", *CSV_COLUMNS))

    def cells(entry: Mapping[str, Any]) -> list[str]:
        out = []
        for col in CSV_COLUMNS:
            value = entry.get(col)
            if value is None or (isinstance(value, float) and math.isnan(value)):
                out.append("")
            else:
                out.append(repr(value) if isinstance(value, float) else str(value))
        return out

    for bone, entry in summary["bones"].items():
        group = "articulated" if entry["articulated"] else "unarticulated"
        writer.writerow([bone, group, *cells(entry)])
    for group, entry in summary["groups"].items():
        writer.writerow([group, group, *cells(entry)])
    writer.writerow(["all", "all", *cells(summary)])
    return buffer.getvalue()


def paper_table_markdown(table: int) -> str:
    """Return the paper's Table 1 or 2 as a Markdown grid (plus its pooled statistics).

    Raises
    ------
    ValueError
        If ``table`` is not 1 or 2.
    """
    if table not in _PAPER_TABLES:
        raise ValueError(f"paper table must be 1 or 2, got {table}")
    data = _PAPER_TABLES[table]
    columns = [
        (f"{bone} ({group})", stats) for group, per_bone in data.items()
        for bone, stats in per_bone.items()
    ]  # fmt: skip
    lines = [f"### {PAPER_CAPTIONS[table]}", "", _bone_grid(columns), ""]
    for group, entry in PAPER_SUMMARY[table].items():
        lines.append(
            f"- {group.capitalize()} bones: translation "
            f"{_pm(*entry['translation_mm'], 'mm')}, rotation {_pm(*entry['rotation_deg'], 'deg')}"
        )
    return "\n".join(lines) + "\n"


def paper_comparison_markdown(summary: Mapping[str, Any], *, table: int = 2) -> str:
    """Render the paper's Table 1 or 2 next to this evaluation's figures.

    Parameters
    ----------
    summary : dict
        Output of :func:`~fluorotrack.evaluation.errors.summarize_errors`.
    table : {1, 2}
        The paper's static (1) or dynamic (2) evaluation.

    Returns
    -------
    str
        Markdown: the pooled mean ± SD per group side by side (paper vs. here), then the
        paper's table and ours in the same layout.
    """
    if table not in _PAPER_TABLES:
        raise ValueError(f"paper table must be 1 or 2, got {table}")
    header = ["", "paper translation", "ours translation", "paper rotation", "ours rotation"]
    rows = []
    for group, paper in PAPER_SUMMARY[table].items():
        ours = summary["groups"].get(group)
        rows.append(
            [
                f"{group} bones",
                _pm(*paper["translation_mm"], "mm"),
                _pm(ours["translation_mean_mm"], ours["translation_sd_mm"], "mm")
                if ours
                else "–",
                _pm(*paper["rotation_deg"], "deg"),
                _pm(ours["rotation_mean_deg"], ours["rotation_sd_deg"], "deg") if ours else "–",
            ]
        )
    parts = [
        f"## Comparison with Ito et al. (2015), Table {table}",
        "",
        _markdown_grid(header, rows),
        "",
        paper_table_markdown(table),
        errors_markdown(summary, title="This evaluation"),
    ]
    return "\n".join(parts)
