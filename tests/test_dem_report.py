"""docs/dem-prediction.md is reproduced by today's code from what the repository keeps: the main
fits' compact copies and the leave-one-run-out scores (inference/fits/prediction). One pair's
report is regenerated from the archive and its rows compared with the committed report's."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "docs" / "dem-prediction.md"
PAIR = "persistent-lift / iid"


def _rows(text: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()
            if line.startswith(f"| {PAIR} |")]  # fmt: skip


@pytest.mark.extended
def test_one_pair_of_the_report_regenerates_from_the_archive(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "inference"))
    import predict_dem

    doc = tmp_path / "dem-prediction.md"
    model, lik = (s.strip() for s in PAIR.split("/"))
    predict_dem.main(["--models", model, "--likelihoods", lik, "--available", "--allow-stale", "--loro", "--scheduler", "none",
                      "--out", str(tmp_path / "fits"), "--doc", str(doc), "--figures", str(tmp_path / "fig")])  # fmt: skip
    new, old = _rows(doc.read_text()), _rows(REPORT.read_text())
    assert "## Leave one run out (training runs) and stacking" in doc.read_text()  # from the archived scores
    assert len(new) >= 8  # summary, misses, speeds, residuals, PSIS, LORO, parameters, fits
    for row in new:
        if row in old:
            continue
        twins = [o for o in old if len(o) == len(row) and o[:5] == row[:5]]
        assert twins, f"a row of {PAIR} that the committed report does not have: {row}"
        weight = 5  # the LORO table's stacking-weight column: over the pairs in a report (one alone: 1)
        assert [c for i, c in enumerate(twins[0]) if i != weight] == [c for i, c in enumerate(row) if i != weight]
    sys.modules.pop("predict_dem", None)
    sys.modules.pop("dem_report", None)
