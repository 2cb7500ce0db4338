import numpy as np
import pytest
from scipy import signal as sps

from fawam.signal import Tare, WrenchFilter, butterworth_sos


def test_filter_online_matches_sosfilt_sample_for_sample():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 6)).cumsum(axis=0)
    f = WrenchFilter()
    online = np.array([f(s) for s in x])
    offline = sps.sosfilt(butterworth_sos(10.0, 120.0, 2), x, axis=0)
    np.testing.assert_array_equal(online, offline)          # bit for bit: the same recurrence
    for order in (1, 4):                                     # one section, and two
        f = WrenchFilter(order=order)
        np.testing.assert_array_equal(np.array([f(s) for s in x]),
                                      sps.sosfilt(butterworth_sos(10.0, 120.0, order), x, axis=0))


def test_filter_in_chunks_keeps_state():
    x = np.random.default_rng(1).normal(size=(240, 6))
    a = WrenchFilter()(x)
    f = WrenchFilter()
    b = np.concatenate([f(x[i:i + 4]) for i in range(0, 240, 4)])
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_filter_is_a_10hz_lowpass():
    t = np.arange(1200) / 120.0
    f = WrenchFilter(channels=1)
    slow = f(np.sin(2 * np.pi * 1.0 * t)[:, None])
    f.reset()
    fast = f(np.sin(2 * np.pi * 40.0 * t)[:, None])
    assert np.ptp(slow[600:]) > 1.9  # 1 Hz passes
    assert np.ptp(fast[600:]) < 0.2  # 40 Hz is cut


def test_filter_refuses_nonfinite_and_keeps_state():
    f = WrenchFilter()
    f(np.ones(6))
    before = f.state_dict()["zi"].copy()
    with pytest.raises(ValueError, match="non-finite"):
        f(np.array([np.nan, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(f.state_dict()["zi"], before)


def test_tare_removes_offset():
    t = Tare()
    t.fit(np.tile([0.5, -0.2, -1.5, 0.01, 0.0, 0.02], (12, 1)))
    np.testing.assert_allclose(t(np.array([0.5, -0.2, 8.5, 0.01, 0.0, 0.02])), [0, 0, 10, 0, 0, 0], atol=1e-12)
