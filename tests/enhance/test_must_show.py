"""Issue 5's must-show on frames degraded with the image-formation model (tools/enhance_compare.py):
at 0.5, 5, 10 and 18 NTU the default pipeline raises UCIQE, UIQM and the pillar detection rate,
without adding false detections."""

from __future__ import annotations

import math

import pytest

from services.enhance.pipeline import DEFAULT_STAGES
from tools.enhance_compare import NTU_LEVELS, eval_frames, evaluate


@pytest.mark.parametrize("ntu", NTU_LEVELS)
def test_default_pipeline_raises_quality_and_detection(ntu: float) -> None:
    frames = list(eval_frames(ntu, 320, 240))
    e = evaluate(ntu, DEFAULT_STAGES, frames=frames)
    assert all(math.isfinite(v) for v in (e.uciqe_raw, e.uciqe, e.uiqm_raw, e.uiqm))
    assert e.uciqe > e.uciqe_raw + 0.05, e
    assert e.uiqm > e.uiqm_raw + 0.5, e
    assert e.detect_rate > e.detect_rate_raw, e
    assert e.false_pos <= e.false_pos_raw, e


def test_off_changes_nothing() -> None:
    frames = list(eval_frames(5.0, 320, 240))[::4]
    e = evaluate(5.0, (), frames=frames)
    # JPEG re-encoding of an unchanged frame moves the metrics only slightly.
    assert e.uciqe == pytest.approx(e.uciqe_raw, abs=0.01)
    assert e.detect_rate == e.detect_rate_raw
