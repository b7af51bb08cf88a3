"""The shared real circle-grid set (../shared/realdata/discocal_rgb_circlegrid; skipped, with the reason, when
it is absent; ``$RGBT_REALDATA`` points elsewhere): 13 hand-held RGB views of a 4 x 3 grid of big circles.

Before issue 9: the grid was found in 7 of 13 views, 3 of them labelled wrongly, fx 499.9 (+0.73%). Now
(measured when written): 13/13 views, centroid calibration fx 488.4 (-1.6%: the centroid bias), unbiased
centres fx 495.7 (-0.12%, 1.3 sigma of the authors' 496.29 ± 0.47), RMS 0.066 px (theirs 0.057).
"""

from __future__ import annotations

import pytest

from benchmarks.realdata import DISCOCAL_REFERENCE, _check_discocal, default_data_dir

DATA = default_data_dir()


@pytest.fixture(scope="module")
def discocal():
    folder = DATA / "discocal_rgb_circlegrid"
    if not folder.is_dir():
        pytest.skip(f"real-data set discocal_rgb_circlegrid not found under {DATA} (the shared real photographs "
                    "are absent)")
    return {r.item: r for r in _check_discocal(folder, False)}


def test_discocal_grid_in_every_view(discocal):
    row = discocal["circle grid views"]
    assert row.ok and row.values["found"] >= 12, (row.found, row.note)


def test_discocal_unbiased_calibration_at_the_reference(discocal):
    row = discocal["unbiased circle centres"]
    v = row.values
    assert row.ok, (row.rms, row.reference, row.note)
    assert v["views_used"] >= 12 and v["rms_px"] <= 0.1
    assert abs(v["fx"] / DISCOCAL_REFERENCE["fx"] - 1) <= 0.002


def test_discocal_centroids_alone_are_biased(discocal):
    """The plain centroid calibration misses the reference by several of its sigmas (what the correction fixes)."""
    v = discocal["centroid calibration (biased)"].values
    ours = discocal["unbiased circle centres"].values
    ref = DISCOCAL_REFERENCE["fx"]
    assert abs(v["fx"] - ref) > 3 * DISCOCAL_REFERENCE["std_fx"] and abs(ours["fx"] - ref) < abs(v["fx"] - ref) / 4
