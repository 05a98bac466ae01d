"""AED / FED / DTW: hand-computed values, the paper's definitions via plain loops, masking rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from training.metrics import (
    aed,
    aed_reference,
    dtw,
    dtw_costs,
    dtw_reference,
    fed,
    fed_reference,
    step_costs,
)


def _random_case(rng: np.random.Generator, n: int, t: int, j: int, p_visible: float = 0.7):
    target = rng.normal(0, 0.1, (n, t, j, 3))
    pred = target + rng.normal(0, 0.02, (n, t, j, 3))
    mask = rng.random((n, t, j)) < p_visible
    if p_visible >= 1.0:
        return pred, target, mask
    mask[0, 2] = False  # a step with no visible joint
    mask[1] = False  # a window with nothing visible
    mask[2, -1] = False  # a window whose final step is invisible
    target[~mask] = np.nan  # invisible targets carry no value
    return pred, target, mask


@pytest.mark.parametrize("seed,t", [(0, 5), (1, 8), (2, 12)])
def test_vectorized_metrics_equal_plain_reference(seed: int, t: int) -> None:
    pred, target, mask = _random_case(np.random.default_rng(seed), 7, t, 4)
    assert aed(pred, target, mask) == pytest.approx(aed_reference(pred, target, mask), rel=1e-12)
    assert fed(pred, target, mask) == pytest.approx(fed_reference(pred, target, mask), rel=1e-12)
    assert dtw(pred, target, mask) == pytest.approx(dtw_reference(pred, target, mask), rel=1e-9)


def test_dtw_chunking_does_not_change_result(monkeypatch: pytest.MonkeyPatch) -> None:
    import training.metrics as m

    pred, target, mask = _random_case(np.random.default_rng(5), 9, 6, 3)
    whole = dtw_costs(pred, target, mask)[0]
    monkeypatch.setattr(m, "_CHUNK_ELEMENTS", 1)  # one window per chunk
    np.testing.assert_allclose(dtw_costs(pred, target, mask)[0], whole, equal_nan=True)


def test_hand_computed_values() -> None:
    # One window, T=2, J=2. Step 0: joint 0 off by 3 cm (x), joint 1 off by 4 cm (y) -> c = 3.5 cm.
    # Step 1: only joint 1 visible, off by 1 cm -> c = 1 cm.
    target = np.zeros((1, 2, 2, 3))
    pred = np.zeros((1, 2, 2, 3))
    pred[0, 0, 0, 0] = 0.03
    pred[0, 0, 1, 1] = 0.04
    pred[0, 1, 1, 2] = 0.01
    pred[0, 1, 0] = 100.0  # invisible target joint: must not count
    mask = np.array([[[True, True], [False, True]]])
    c, valid = step_costs(pred, target, mask)
    np.testing.assert_allclose(c, [[0.035, 0.01]])
    assert valid.all()
    assert aed(pred, target, mask) == pytest.approx(0.0225)
    assert fed(pred, target, mask) == pytest.approx(0.01)
    # C = [[0.035, |(0,0,0)-(0,0,0)| on joint1 = 0.04], [|p1 - t0| mean(0.03?..)]]: compute by hand.
    # C[0,0]=0.035, C[0,1]=|p0_j1 - 0| = 0.04, C[1,0]=mean(|p1_j0|=100*sqrt3, |p1_j1|=0.01),
    # C[1,1]=0.01. Best path (0,0)->(1,1): 0.035 + 0.01.
    assert dtw(pred, target, mask) == pytest.approx(0.045)


def test_constant_offset_gives_dtw_horizon_times_aed() -> None:
    t = 16
    target = np.repeat(np.random.default_rng(0).normal(0, 0.1, (3, 1, 42, 3)), t, axis=1)
    pred = target + np.array([0.0, 0.0, 0.02])
    mask = np.ones((3, t, 42), bool)
    assert aed(pred, target, mask) == pytest.approx(0.02)
    assert fed(pred, target, mask) == pytest.approx(0.02)
    assert dtw(pred, target, mask) == pytest.approx(t * 0.02)


def test_dtw_drops_target_steps_without_visible_joint() -> None:
    rng = np.random.default_rng(3)
    pred, target, _ = _random_case(rng, 4, 6, 5, p_visible=1.0)
    mask = np.ones((4, 6, 5), bool)
    mask[:, 3] = False  # target step 3 has no visible joint anywhere
    dropped = np.delete(np.arange(6), 3)
    # Same as aligning the full prediction against the target without step 3.
    expected = dtw_reference(pred, target[:, dropped], mask[:, dropped])
    assert dtw(pred, target, mask) == pytest.approx(expected, rel=1e-9)


def test_windows_without_visible_joints_are_excluded_and_all_empty_is_nan() -> None:
    pred, target, mask = _random_case(np.random.default_rng(1), 3, 4, 2, p_visible=1.0)
    mask[:] = True
    base = (aed(pred[:1], target[:1], mask[:1]), dtw(pred[:1], target[:1], mask[:1]))
    mask[1:] = False
    assert aed(pred, target, mask) == pytest.approx(base[0])
    assert dtw(pred, target, mask) == pytest.approx(base[1])
    mask[:] = False
    assert math.isnan(aed(pred, target, mask))
    assert math.isnan(fed(pred, target, mask))
    assert math.isnan(dtw(pred, target, mask))


def test_shape_errors_are_clear() -> None:
    with pytest.raises(ValueError, match="mask"):
        aed(np.zeros((1, 2, 3, 3)), np.zeros((1, 2, 3, 3)), np.ones((1, 2), bool))
    with pytest.raises(ValueError, match="pred"):
        aed(np.zeros((1, 2, 3, 3)), np.zeros((1, 2, 4, 3)), np.ones((1, 2, 3), bool))


def test_per_window_values_aggregate_to_the_metrics() -> None:
    from training.metrics import per_window

    pred, target, mask = _random_case(np.random.default_rng(7), 8, 6, 3)
    w = per_window(pred, target, mask)
    assert np.nanmean(w["aed"]) == pytest.approx(aed(pred, target, mask), rel=1e-12)
    assert np.nanmean(w["fed"]) == pytest.approx(fed(pred, target, mask), rel=1e-12)
    assert np.nanmean(w["dtw"]) == pytest.approx(dtw(pred, target, mask), rel=1e-12)
    assert np.isnan(w["aed"][1]) and np.isnan(w["dtw"][1]) and np.isnan(w["fed"][2])
