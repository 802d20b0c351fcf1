"""tools/results_table.py: one row of several eval reports side by side."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_table  # noqa: E402


def report(path, phy, mdev):
    metrics = {"prompts": 2, "samples": 4, "phy": phy, "c_f1": 0.5, "mdev_mm": mdev, "sd_cm": None}
    rows = [{"name": "all", "metrics": metrics, "truth_metrics": {**metrics, "phy": 1.0, "samples": 2}},
            {"name": "Bim.-Art.", "metrics": {**metrics, "phy": 0.25}, "truth_metrics": metrics}]
    path.write_text(json.dumps({"rows": rows}))
    return path


def test_rows_of_several_reports_and_the_truth(tmp_path, capsys):
    a, b = report(tmp_path / "a.json", 0.5, 1.234), report(tmp_path / "b.json", 0.75, None)
    assert results_table.main([f"model={a}", f"other={b}", "--truth", "--seconds", "model=2.5"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("|  | prompts | samples | Phy↑") and lines[0].endswith("| MDev↓ mm | s/seq |")
    assert lines[2].startswith("| model | 2 | 4 | 0.500 | 0.500 |") and lines[2].endswith("| 1.23 | 2.5 |")
    assert lines[3].startswith("| other | 2 | 4 | 0.750 |") and lines[3].endswith("| - | - |")
    assert lines[4].startswith("| ground truth | 2 | 2 | 1.000 |")
    assert " - " in lines[2], "SD without a value"
    assert results_table.main([f"model={a}", "--row", "Bim.-Art."]) == 0
    assert "| model | 2 | 4 | 0.250 |" in capsys.readouterr().out


def test_a_missing_row_names_the_rows_there(tmp_path, capsys):
    a = report(tmp_path / "a.json", 0.5, 1.0)
    with pytest.raises(SystemExit):
        results_table.main([f"model={a}", "--row", "Single-Rig."])
    assert "rows: ['all', 'Bim.-Art.']" in capsys.readouterr().err
