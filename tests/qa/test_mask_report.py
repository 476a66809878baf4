"""The QA report shows a dataset's static-overlay mask (a plot and the masked share)."""

import json

from nvsaug.qa.config import QAConfig
from nvsaug.qa.report import main


def test_report_shows_the_mask(overlay_dataset, tmp_path):
    html = main(QAConfig(stats_width=96), [overlay_dataset], tmp_path / "qa")
    rep = json.loads((tmp_path / "qa" / "report.json").read_text())
    m = rep["datasets"][0]["mask"]
    share = json.loads((overlay_dataset / "dataset.json").read_text())["provenance"]["mask"]["masked_share"]
    assert m["method"] == "detected" and abs(m["masked_share"] - share) < 1e-6
    assert (tmp_path / "qa" / m["plot"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "static-overlay mask" in html.read_text()
