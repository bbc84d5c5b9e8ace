"""``harpnext report``: the page's content, and a real headless Chromium loading it offline."""

from __future__ import annotations

import json
import os
import re

import pytest

from pipeline.cli import main
from pipeline.review.report import fleet_report_html, number_text
from tests.helpers.browser import check_page, chromium_path
from tests.helpers.scene import label_scene, write_scene_log

# Skipped on a machine without chromium; under CI (which installs it) a missing browser fails instead.
needs_chromium = pytest.mark.skipif(
    chromium_path() is None and os.environ.get("CI", "").lower() != "true",
    reason="no chromium on PATH (.ci/run installs Debian's chromium)",
)


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    return label_scene(write_scene_log(d / "scene.mcap", scans=3), d / "drive.mcap")


@pytest.fixture(scope="module")
def page(labelled, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "report.html"
    assert main(["report", str(labelled), "-o", str(out), "--review", "2"]) == 0
    return out


def test_report_holds_facts_charts_review_and_the_table_ii_row(page):
    html = page.read_text()
    assert "0" * 64 in html and "nuscenes" in html  # weights sha256 and preset from the harpnext record
    assert re.search(r"<td>device</td><td>cpu</td>", html) and re.search(
        r"<td>precision</td><td>fp32</td>", html
    )
    assert "Class shares" in html and "over time" in html and "Score histogram per class" in html
    assert "Mean score per scan" in html
    assert html.count('src="data:image/png;base64,') == 2  # the two scans to review, rendered
    assert "Table II row" in html
    # scene: car and road agree, the far-left ground is terrain vs driveable_surface
    row = re.search(r"<td>HARP-NeXt \(this log\)</td>(.*?)</tr>", html).group(1)
    cells = re.findall(r'<td class="num">([^<]*)</td>', row)
    assert len(cells) == 17  # mIoU + 16 classes
    assert cells[1 + 3] == "100.0"  # car
    assert float(cells[1 + 10]) < 100.0 and cells[1 + 13] == "0.0"  # driveable_surface, terrain
    assert "http://" not in html and "https://" not in html  # nothing to fetch


@needs_chromium
def test_report_loads_in_headless_chromium_without_errors(page, tmp_path):
    result = check_page(page)
    assert result.errors == []
    assert len(result.images) == 2
    assert all(isinstance(i, list) and i[0] > 0 and i[1] > 0 for i in result.images), result.images
    assert result.title == "harpnext report: drive.mcap"
    assert result.screenshot[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "report.png").write_bytes(result.screenshot)


@needs_chromium
def test_a_broken_image_is_caught(tmp_path):
    """The check can fail: a page with an undecodable image and a console error."""
    bad = tmp_path / "bad.html"
    bad.write_text(
        '<!doctype html><html><head><meta charset="utf-8"><title>t</title></head><body>'
        '<img src="data:image/png;base64,AAAA"><script>console.error("boom")</script></body></html>'
    )
    result = check_page(bad)
    assert any("boom" in e for e in result.errors)
    assert isinstance(result.images[0], str) and result.images[0].startswith("error")


def _fleet(tmp_path):
    out = tmp_path / "fleet_out"
    (out / "_harpnext").mkdir(parents=True)
    report = {
        "run": {"weights_sha256": "ab" * 32, "preset": "nuscenes"},
        "totals": {"inputs": 3, "done": 2, "failed": 1, "scans": 40},
        "class_shares": {"car": 0.2, "driveable_surface": 0.7, "ignored": 0.1},
        "review_first": [{"log": "a.mcap", "topic": "/lidar", "log_time_ns": 5, "mean_score": 0.41}],
        "inputs": [
            {"input": "a.mcap", "status": "done", "output": "a.labelled.mcap", "scans": 20, "points": 100},
            {"input": "b.bag", "status": "done", "output": "b.labelled.mcap", "scans": 20, "points": 90},
            {"input": "c.mcap", "status": "failed", "error": "c.mcap: truncated <chunk>", "attempts": 2},
            "not a record",
        ],
    }
    (out / "_harpnext" / "report.json").write_text(json.dumps(report))
    return out


def test_fleet_report_lists_every_log_and_the_failures(tmp_path):
    out = _fleet(tmp_path)
    html_path = tmp_path / "fleet.html"
    assert main(["report", str(out), "-o", str(html_path)]) == 0
    html = html_path.read_text()
    assert "Logs (3)" in html and "Failures (1)" in html
    assert "a.mcap" in html and "b.bag" in html
    assert "c.mcap: truncated &lt;chunk&gt;" in html  # escaped
    if chromium_path() is not None:
        result = check_page(html_path)
        assert result.errors == [] and result.title.startswith("harpnext fleet report")


def test_report_refuses_bad_inputs(tmp_path, labelled, page, capsys):
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "r.html")]) == 1
    assert "not a fleet output" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()
    (tmp_path / "_harpnext").mkdir()
    (tmp_path / "_harpnext" / "report.json").write_text("{broken")
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "r.html")]) == 1
    assert main(["report", str(labelled), "-o", str(page)]) == 1  # exists, no --overwrite


def test_time_charts_of_long_logs_are_binned():
    """An hour of scans draws 300 samples per chart, each the mean of its bin."""
    import numpy as np

    from pipeline.review.report import MAX_POINTS, _binned

    t = np.arange(36_000, dtype=np.float64)[::-1] * 0.1
    v = np.stack([t, 2 * t], 1)
    bt, bv = _binned(t, v)
    assert bt.shape == (MAX_POINTS,) and bv.shape == (MAX_POINTS, 2)
    assert np.all(np.diff(bt) > 0)
    np.testing.assert_allclose(bv[:, 0], bt)
    np.testing.assert_allclose(bv[:, 1], 2 * bt)


def test_fleet_report_shows_dicts_as_tables_and_rounds_floats(tmp_path):
    out = _fleet(tmp_path)
    path = out / "_harpnext" / "report.json"
    report = json.loads(path.read_text())
    report["run"].update(
        {
            "settings": {"precision": "bf16", "bad_messages": "skip"},
            "wall_s": 12.345678901,
            "scans_per_s": 0.0123456,
        }
    )
    report["totals"]["label_seconds"] = 1234.5678
    report["workers"] = [
        {"worker": "w0", "device": "cpu", "logs": 2, "seconds": 3.14159265, "scans_per_s": 12.7323954}
    ]
    report["inputs"][0]["seconds"] = 1.23456789
    path.write_text(json.dumps(report))
    html = fleet_report_html(out)
    assert "{" not in html.split("</style>", 1)[1] and "&#x27;" not in html  # no Python dict reprs
    assert "<td>settings</td><td><table><tr><td>precision</td><td>bf16</td></tr>" in html
    assert "<td>wall_s</td><td>12.35</td>" in html and "<td>scans_per_s</td><td>0.0123</td>" in html
    assert "1,235" in html and "1234.5678" not in html and "1.23456789" not in html
    assert "<h2>Workers</h2>" in html and "<td>3.14</td>" in html and "<td>12.73</td>" in html
    assert ">1.23</td>" in html


def test_number_text() -> None:
    assert [number_text(v) for v in (0.0, 0.41, 0.000123456, 3.14159, 999.994, 1234567.8)] == [
        "0",
        "0.41",
        "0.000123",
        "3.14",
        "999.99",
        "1,234,568",
    ]
