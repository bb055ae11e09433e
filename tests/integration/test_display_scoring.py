"""The harness scores the display images ibr shows: one sRGB transfer for both (`ibr.display`)."""
from __future__ import annotations

from harness.score import metrics
from ibr.display import display_values


def test_the_harness_scores_what_ibr_shows():
    assert metrics.display_floats is display_values
