import csv
import io

import numpy as np
import pytest

from fluorotrack.evaluation.errors import compute_errors, summarize_errors
from fluorotrack.evaluation.tables import (
    CSV_COLUMNS,
    PAPER_SUMMARY,
    PAPER_TABLE_1,
    PAPER_TABLE_2,
    errors_csv,
    errors_markdown,
    paper_comparison_markdown,
    paper_table_markdown,
)


def _summary():
    truth = {b: {k: np.eye(4) for k in range(4)} for b in ("talus", "calcaneus")}
    result = {b: {} for b in truth}
    for k in range(4):
        for i, b in enumerate(truth):
            tf = np.eye(4)
            tf[:3, 3] = [0.1 * (k + 1) * (i + 1), 0.0, 0.0]
            result[b][k] = tf
    del result["calcaneus"][2]
    table = compute_errors(truth, result, {b: np.eye(4) for b in truth})
    return summarize_errors(table, unarticulated=["calcaneus"])


def test_paper_constants_match_the_paper_text():
    # spot checks against the paper's Tables 1 and 2 and its Results section
    assert PAPER_TABLE_1["articulated"]["calcaneus"]["dx"] == (0.28, 0.12)
    assert PAPER_TABLE_1["unarticulated"]["talus"]["psi"] == (0.13, 0.11)
    assert PAPER_TABLE_2["articulated"]["navicular"]["dy"] == (0.62, 0.23)
    assert PAPER_TABLE_2["unarticulated"]["calcaneus"]["phi"] == (0.25, 0.26)
    assert PAPER_SUMMARY[1]["articulated"]["translation_mm"] == (0.27, 0.19)
    assert PAPER_SUMMARY[2]["articulated"]["rotation_deg"] == (0.42, 0.30)
    for table in (PAPER_TABLE_1, PAPER_TABLE_2):
        for per_bone in table.values():
            for stats in per_bone.values():
                assert sorted(stats) == sorted(["dx", "dy", "dz", "theta", "phi", "psi"])


def test_markdown_and_csv():
    summary = _summary()
    md = errors_markdown(summary)
    assert "| error | talus (articulated) | calcaneus (unarticulated) |" in md
    # talus |dx| = 0.1, 0.2, 0.3, 0.4: mean 0.25, SD 0.129
    # calcaneus |dx| = 0.2, 0.4, 0.8 (frame 2 missing): mean 0.467, SD 0.306
    assert "| dx (mm) | 0.25 (0.13) | 0.47 (0.31) |" in md
    assert "Truth frames with no result: 1" in md
    rows = list(csv.DictReader(io.StringIO(errors_csv(summary))))
    assert [r["bone"] for r in rows] == ["talus", "calcaneus", "articulated", "unarticulated",
                                         "all"]
    assert set(CSV_COLUMNS) <= set(rows[0])
    assert float(rows[0]["dx_mean_mm"]) == pytest.approx(0.25)
    assert rows[1]["missing"] == "1"
    assert rows[0]["dy_sd_mm"] == "0.0"


def test_paper_comparison():
    summary = _summary()
    md = paper_comparison_markdown(summary, table=1)
    assert "0.27 ± 0.19 mm" in md and "0.15 ± 0.12 mm" in md
    assert "| dx (mm) | 0.28 (0.12) |" in paper_table_markdown(1)
    assert "This evaluation" in md
    with pytest.raises(ValueError):
        paper_table_markdown(3)
