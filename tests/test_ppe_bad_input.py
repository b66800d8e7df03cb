"""Bad input: clear errors for the wrong shape or dtype, invalid results with a reason otherwise."""

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sail_rig.optics import SensorParams, render_peaks
from sail_rig.ppe import METHODS, REASONS, estimate, estimate_batch, prepare_image

P = SensorParams()
SX, SY = P.pair_spacing_px
M = np.array([-30.4, -30.4 + SX, 25.3, 25.3 + SY])
N = np.arange(256) - 128


def clean(seed=0):
    return render_peaks(P, M, np.random.default_rng(seed))


def assert_invalid(image, reason):
    for method in METHODS:
        r = estimate(image, P, method)
        assert not r.valid, method
        assert r.reason == reason, (method, r.reason)
        assert np.all(np.isnan(r.sun_vector))


def test_clean_image_is_valid():
    for method in METHODS:
        r = estimate(clean(), P, method)
        assert r.valid and r.reason == "" and np.all(np.isfinite(r.sun_vector))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_pixels(bad):
    img = clean()
    img[77] = bad
    assert_invalid(img, "non-finite pixels")


def test_all_dark_image():
    assert_invalid(np.zeros(256), "no signal")
    assert_invalid(np.random.default_rng(1).normal(0, 0.01, 256), "no signal")  # lamp off, float
    assert_invalid(np.full(256, 812, dtype=np.uint16), "no signal")  # lamp off, constant counts
    assert_invalid(np.random.default_rng(2).integers(90, 110, 256).astype(np.uint16), "no signal")


def test_saturated_flat_top():
    assert_invalid(np.minimum(clean() * 3, 1.0), "saturated")
    counts = np.minimum(np.round(100 + 4000 * np.clip(clean(), 0, None)), 1500).astype(np.uint16)
    assert_invalid(counts, "saturated")


def test_fewer_than_three_peaks():
    two = render_peaks(P, M, np.random.default_rng(3), amplitudes=[1, 1, 0, 0])
    assert_invalid(two, "fewer than three peaks")
    one = render_peaks(P, M, np.random.default_rng(3), amplitudes=[1, 0, 0, 0])
    assert_invalid(one, "fewer than three peaks")


def test_more_than_four_candidates():
    # a spurious peak is rejected by the spacings ...
    img = clean() + 0.9 * np.exp(-0.5 * ((N - 80.0) / 0.9) ** 2)
    for method in METHODS:
        assert estimate(img, P, method).valid
    # ... but a comb of peaks at spacings no pair has is not a sun image
    comb = sum((1 - 0.01 * k) * np.exp(-0.5 * ((N - c) / 0.9) ** 2) for k, c in enumerate(range(-120, 121, 17)))
    assert_invalid(comb, "no consistent pairing")
    # nor are peaks at random places
    rng = np.random.default_rng(7)
    for _ in range(5):
        pos = rng.choice(np.arange(-120, 120, 4), 6, replace=False)
        img = sum(np.exp(-0.5 * ((N - c) / 0.9) ** 2) for c in pos) + rng.normal(0, 0.01, 256)
        for method in METHODS:
            r = estimate(img, P, method)
            assert r.valid is False or np.all(np.isfinite(r.sun_vector))


def test_peak_off_array():
    # the second peak of a pair falls off the array end: the others pair up only with it there
    for m in ([120.0, 120.0 + SX, 30.2, 30.2 + SY], [-20.0, -20.0 + SX, -100.0, -100.0 + SY]):
        img = render_peaks(P, np.array(m), np.random.default_rng(1))
        assert_invalid(img, "peak off array")


def test_beyond_critical_angle():
    # peaks of no sun direction: pair means too far out for Eqs. 4-8 (|s| > 1/n)
    q = P.replace(h=0.4e-3)  # a thin mask: the array reaches past the critical angle
    m = np.array([-110.0, -110.0 + SX, 90.0, 90.0 + SY])
    r = estimate(render_peaks(q, m, np.random.default_rng(1)), q, "nlsq_model")
    assert not r.valid and r.reason == "beyond critical angle"
    assert np.all(np.isnan(r.sun_vector))


def test_wrong_length_and_shape():
    with pytest.raises(ValueError, match="256 pixels"):
        estimate(np.zeros(255), P)
    with pytest.raises(ValueError, match="256 pixels"):
        estimate(np.zeros((2, 256)), P)
    with pytest.raises(ValueError, match=r"\(B, 256\)"):
        estimate_batch(np.zeros(256), P)
    with pytest.raises(ValueError, match=r"\(B, 256\)"):
        estimate_batch(np.zeros((3, 200)), P)


@pytest.mark.parametrize("arr", [np.zeros(256, dtype=bool), np.array(["a"] * 256), np.zeros(256, dtype=complex),
                                 np.array([None] * 256, dtype=object)])
def test_wrong_dtype(arr):
    with pytest.raises(TypeError, match="dtype"):
        estimate(arr, P)


def test_bad_method_and_options():
    with pytest.raises(ValueError, match="unknown PPE method"):
        estimate(clean(), P, "fft")
    with pytest.raises(TypeError, match="no option"):
        estimate(clean(), P, "peak", q=2)
    with pytest.raises(TypeError, match="SensorParams"):
        estimate(clean(), {"psi": -0.79})


def test_batch_mixes_good_and_bad():
    imgs = np.stack([clean(1), np.zeros(256), clean(2), np.where(N == 3, np.nan, clean(3))])
    r = estimate_batch(imgs, P, "nlsq")
    assert list(r.valid) == [True, False, True, False]
    assert list(r.reason) == ["", "no signal", "", "non-finite pixels"]
    assert np.all(np.isfinite(r.sun_vector[[0, 2]])) and np.all(np.isnan(r.sun_vector[[1, 3]]))
    assert list(r.image_class) == [0, -1, 0, -1]


def test_prepare_image():
    counts = np.array([[10, 20, 110], [5, 5, 5]], dtype=np.uint16)
    assert np.allclose(prepare_image(counts), [[0, 0.1, 1.0], [0, 0, 0]])
    f = np.array([0.1, 0.5, 1.2], dtype=np.float32)
    out = prepare_image(f)
    assert out.dtype == np.float64 and np.allclose(out, f)
    with pytest.raises(TypeError):
        prepare_image(np.array([True, False]))


def _check_result(r):
    assert isinstance(r.valid, bool)
    if r.valid:
        assert r.reason == ""
        assert np.all(np.isfinite(r.peaks)) and np.all(np.isfinite(r.sun_vector))
        assert abs(np.linalg.norm(r.sun_vector) - 1) < 1e-9 and r.sun_vector[2] < 0
        assert 0 <= r.image_class <= 4
    else:
        assert r.reason in REASONS
        assert np.all(np.isnan(r.sun_vector))


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
images = st.one_of(
    hnp.arrays(np.float64, 256, elements=floats),
    hnp.arrays(np.float64, 256, elements=st.floats(-0.1, 2.0)),
    hnp.arrays(np.uint16, 256),
    hnp.arrays(np.int32, 256, elements=st.integers(-5, 5)),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(images, st.sampled_from(METHODS))
def test_random_images_never_crash(img, method):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not even a numpy warning
        _check_result(estimate(img, P, method))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-125, 125), st.floats(0.0, 3.0)), min_size=0, max_size=9),
       st.floats(0.0, 0.2), st.integers(0, 2**32 - 1), st.sampled_from(METHODS))
def test_random_peak_images_never_crash(peaks, noise, seed, method):
    img = np.random.default_rng(seed).normal(0, noise, 256)
    for c, a in peaks:
        img = img + a * np.exp(-0.5 * ((N - c) / 0.9) ** 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _check_result(estimate(img, P, method))


def test_wild_float_values():
    assert_invalid(clean() * 1e200, "pixels out of range")
    assert_invalid(clean() * 1e-200, "pixels out of range")
    # any sane scale of a float image is fine: amplitudes are fitted
    for method in METHODS:
        assert estimate(clean() * 40.0, P, method).valid


def test_empty_batch_and_other_containers():
    for method in METHODS:
        r = estimate_batch(np.zeros((0, 256)), P, method)
        assert len(r) == 0 and r.peaks.shape == (0, 4) and r.sun_vector.shape == (0, 3)
    img = clean()
    assert estimate(list(img), P).valid
    assert estimate(img.astype(np.float32), P).valid
    assert estimate(np.round(img.clip(0) * 200).astype(np.uint8), P).valid
