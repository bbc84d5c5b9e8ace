"""The ``--review K`` rankings: each picks its own scans from the same summaries, the default is the
measured one, and ``export --rank`` reaches them (entropy only from a log labelled with entropy)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harpnext.errors import InputError
from pipeline.cli import main
from pipeline.review.labelled_log import iter_frames, open_labelled
from pipeline.review.ranking import DEFAULT_RANKING, DEFAULT_SPREAD, RANKINGS, ScanSummary, rank, summarise
from tests.helpers.scene import label_scene, write_scene_log


def scans() -> list[ScanSummary]:
    """Four scans on which score, entropy and balanced each pick a different pair."""
    rows = [  # mean score, mean entropy, uncertain mass of classes 0 (common), 1 and 2 (rare)
        (0.50, 0.30, [10.0, 0.0, 0.0]),
        (0.60, 0.60, [9.0, 0.0, 0.0]),
        (0.70, 0.20, [0.0, 0.0, 0.5]),
        (0.55, 0.50, [8.0, 0.2, 0.0]),
    ]
    return [ScanSummary(i, 100 + i, m, 0.0, e, np.array(c)) for i, (m, e, c) in enumerate(rows)]


def picked(ranking: str) -> list[int]:
    return [s.seq for s in rank(scans(), 2, ranking)]


def test_each_ranking_picks_its_own_scans():
    assert picked("score") == [0, 3]  # lowest mean score
    assert picked("entropy") == [1, 3]  # highest mean entropy
    assert picked("balanced") == [3, 2]  # the scans holding the rare classes' uncertain points
    assert DEFAULT_RANKING == "score"  # the measured default (docs/review.md); change it with its figures
    assert DEFAULT_SPREAD  # measured too (benchmarks/README.md, the annotation loop)
    with pytest.raises(InputError, match="unknown ranking"):
        rank(scans(), 2, "loss")


def test_summary_counts_labelled_points_only():
    labels = np.array([0, 0, 2, 255], dtype=np.uint8)
    scores = np.array([0.9, 0.5, 0.25, 0.0], dtype=np.float32)
    s = summarise(7, 9, labels, scores, np.array([0.1, 0.3, 0.8, 1.0]), classes=3, threshold=0.5)
    np.testing.assert_allclose(s.class_mass, [0.6, 0.0, 0.75])
    assert s.mean_entropy == pytest.approx(0.4)
    assert s.mean_score == pytest.approx(0.55)
    assert rank([s], 1, "entropy") == [s]
    no_entropy = summarise(0, 0, labels, scores, None, classes=3, threshold=0.5)
    with pytest.raises(InputError, match="--uncertainty"):
        rank([no_entropy], 1, "entropy")


def test_export_rank_option(tmp_path):
    src = write_scene_log(tmp_path / "scene.mcap", scans=3)
    plain = label_scene(src, tmp_path / "plain.mcap")
    sure = label_scene(src, tmp_path / "drive.mcap", uncertainty=True)
    out = tmp_path / "default"
    assert main(["export", str(plain), "--to", "pcd", "-o", str(out), "--review", "1"]) == 0
    assert json.loads((out / "review.json").read_text())["ranking"] == DEFAULT_RANKING
    assert main(["export", str(plain), "-o", str(tmp_path / "e"), "--review", "1", "--rank", "entropy"]) == 1
    assert main(["export", str(plain), "-o", str(tmp_path / "x"), "--review", "1", "--rank", "loss"]) == 2
    frames = list(iter_frames(open_labelled(sure), truth=False))
    for ranking in RANKINGS:
        out = tmp_path / ranking
        assert main(["export", str(sure), "-o", str(out), "--review", "2", "--rank", ranking]) == 0
        index = json.loads((out / "review.json").read_text())
        assert index["ranking"] == ranking
        assert len(index["scans"]) == 2 and len(list(out.glob("*.pcd"))) == 2
        # the rule's entropy is 1 - score: the least sure scans (the last ones) come first
        if ranking != "balanced":
            assert [s["log_time_ns"] for s in index["scans"]] == [f.log_time_ns for f in frames[:0:-1]]
        assert all("mean_entropy" in s for s in index["scans"])


def run_of_doubt() -> list[ScanSummary]:
    """Twelve scans in log order whose six least sure are one run (scans 6-11), as one hard scene."""
    means = [0.90, 0.80, 0.85, 0.70, 0.88, 0.75, 0.50, 0.40, 0.45, 0.42, 0.48, 0.41]
    mass = [np.array([1.0 - m, 0.0]) for m in means]
    return [
        ScanSummary(i, 100 + i, m, 0.0, 1.0 - m, c) for i, (m, c) in enumerate(zip(means, mass, strict=True))
    ]


@pytest.mark.parametrize("ranking", RANKINGS)
def test_spread_takes_one_scan_from_each_stretch_of_the_log(ranking):
    together = [s.seq for s in rank(run_of_doubt(), 3, ranking)]
    spread = [s.seq for s in rank(run_of_doubt(), 3, ranking, spread=True)]
    assert len(spread) == 3 and sorted(s // 4 for s in spread) == [0, 1, 2]  # stretches 0-3, 4-7, 8-11
    if ranking != "balanced":
        assert together == [7, 11, 9]  # the run itself
        assert spread == [7, 11, 3]  # each stretch's least sure, in review order
    assert [s.seq for s in rank(run_of_doubt(), 20, ranking, spread=True)] == sorted(
        range(12), key=lambda i: [s.seq for s in rank(run_of_doubt(), 20, ranking)].index(i)
    )  # more scans asked than the log has: every scan, in the ranking's order


def test_export_spread_option_is_recorded(tmp_path):
    src = write_scene_log(tmp_path / "scene.mcap", scans=4)
    log = label_scene(src, tmp_path / "drive.mcap")
    for flag, spread in (("--spread", True), ("--no-spread", False)):
        out = tmp_path / flag
        assert main(["export", str(log), "-o", str(out), "--review", "2", flag]) == 0
        index = json.loads((out / "review.json").read_text())
        assert index["spread"] is spread and len(index["scans"]) == 2
        if spread:
            stretch = {
                f.log_time_ns: i // 2 for i, f in enumerate(iter_frames(open_labelled(log), truth=False))
            }
            assert sorted(stretch[s["log_time_ns"]] for s in index["scans"]) == [0, 1]
