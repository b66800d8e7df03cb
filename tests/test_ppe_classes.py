"""Table 2 image classes: the four overlap cases, partial overlaps, detection and pairing details."""

import numpy as np
import pytest

from sail_rig.optics import SensorParams, angle_between, render_peaks, solve_sun_vector
from sail_rig.ppe import IMAGE_CLASS_NAMES, METHODS, estimate, estimate_batch
from sail_rig.ppe.classify import classify
from sail_rig.ppe.detect import detect

P = SensorParams()
SX, SY = P.pair_spacing_px


def overlap_peaks(image_class, x1, delta):
    """Logical peaks with the Table 2 pair of ``image_class`` ``delta`` pixels apart."""
    y1 = {1: x1, 2: x1 + SX, 3: x1 - SY, 4: x1 + SX - SY}[image_class] + delta
    return np.array([x1, x1 + SX, y1, y1 + SY])


@pytest.mark.parametrize("image_class", [1, 2, 3, 4])
def test_overlap_class_detected_and_fitted(image_class):
    m = np.array([overlap_peaks(image_class, x1, d) for x1 in (-40.3, -12.6, 3.2, 17.8) for d in (0.0, 0.4, -0.8)])
    s0, ok = solve_sun_vector(P, m)
    assert ok.all()
    imgs = render_peaks(P, m, np.random.default_rng(image_class))
    for method in METHODS:
        r = estimate_batch(imgs, P, method)
        assert r.valid.all(), (method, set(r.reason[~r.valid]))
        assert np.all(r.image_class == image_class), (method, r.image_class)
        assert r.image_class_name[0] == IMAGE_CLASS_NAMES[image_class]
        err = np.degrees(angle_between(r.sun_vector, s0))
        if method in ("peak", "centroid"):
            assert err.max() < 2.0
            # both logical peaks sit on the one shared physical peak
            shared = {1: (0, 2), 2: (1, 2), 3: (0, 3), 4: (1, 3)}[image_class]
            assert np.allclose(r.peaks[:, shared[0]], r.peaks[:, shared[1]])
        else:
            lim = 0.08 if method == "nlsq" else 0.05  # the Gaussian template is the coarser model
            assert err.max() < lim, method
            assert np.abs(r.peaks - m).max() < lim + 0.01, method


def test_four_peak_images_are_class_0():
    m = np.array([[-50.2, -50.2 + SX, 40.7, 40.7 + SY], [10.5, 10.5 + SX, -20.1, -20.1 + SY]])
    r = estimate_batch(render_peaks(P, m, np.random.default_rng(1)), P, "nlsq")
    assert np.all(r.image_class == 0) and r.valid.all()
    assert r[0].image_class_name == "four peaks"
    assert np.abs(r.peaks - m).max() < 0.05


@pytest.mark.parametrize("delta", [1.5, 2.5, 3.5, 5.0])
def test_partial_overlaps_stay_accurate(delta):
    # the near-overlap band: either class (merged or resolved) must give a good fit
    m = np.array([overlap_peaks(c, x1, s * delta) for c in (1, 2, 3, 4) for x1 in (-30.1, 8.4) for s in (-1, 1)])
    s0, _ = solve_sun_vector(P, m)
    imgs = render_peaks(P, m, np.random.default_rng(int(delta * 10)))
    for method in ("linear_phase", "nlsq", "nlsq_model"):
        r = estimate_batch(imgs, P, method)
        assert r.valid.all()
        assert np.degrees(angle_between(r.sun_vector, s0)).max() < 0.1, method


def test_unequal_amplitudes_four_peaks():
    m = np.array([-30.4, -30.4 + SX, 25.3, 25.3 + SY])
    img = render_peaks(P, m, np.random.default_rng(4), amplitudes=[0.7, 1.1, 0.9, 0.6])
    r = estimate(img, P, "nlsq_model")
    assert r.valid and np.abs(r.peaks - m).max() < 0.03


def test_tie_rule_finds_a_flat_pair_once():
    x = np.zeros((1, 256))
    x[0, 50:52] = 1.0  # two equal top pixels
    x[0, 49] = x[0, 52] = 0.3
    c = detect(x)
    assert c.count[0] == 1 and c.index[0, 0] == 50  # '>' left, '>=' right: the left one


def test_threshold_drops_background_bumps():
    rng = np.random.default_rng(0)
    m = np.array([-30.4, -30.4 + SX, 25.3, 25.3 + SY])
    img = render_peaks(P, m, rng)[None]
    c = detect(img)
    assert c.count[0] == 4
    assert np.array_equal(np.sort(c.index[0, :4]) - 128, np.sort(np.round(m)).astype(int))


def test_three_pixel_fallback():
    # peaks two pixels apart defeat the five-pixel window; with only two found it falls back
    x = np.zeros((1, 256))
    x[0, [100, 102]] = 1.0
    x[0, 101] = 0.2
    x[0, 150] = 0.9
    assert detect(x).count[0] == 3
    x5 = x.copy()
    x5[0, 200] = 0.8  # three found by the five-pixel window: no fallback
    c = detect(x5)
    assert c.count[0] == 3 and 102 not in c.index[0]


def test_hysteresis_merges_a_noisy_top():
    x = np.zeros((1, 256))
    x[0, 60:67] = [0.1, 0.5, 0.95, 0.9, 0.97, 0.5, 0.1]  # dip 0.9: one physical peak
    assert detect(x).count[0] == 1


def test_spurious_peak_rejected_by_spacing():
    m = np.array([-30.4, -30.4 + SX, 25.3, 25.3 + SY])
    s0, _ = solve_sun_vector(P, m)
    n = np.arange(256) - 128
    for where, amp in ((-100.0, 1.5), (70.0, 0.8), (-22.0, 0.9)):
        img = render_peaks(P, m, np.random.default_rng(3)) + amp * np.exp(-0.5 * ((n - where) / 0.9) ** 2)
        for method in METHODS:
            r = estimate(img, P, method)
            assert r.valid, (where, method, r.reason)
            assert r.image_class == 0
            assert np.abs(r.peaks - m).max() < (1.0 if method == "peak" else 0.5)


def test_earth_albedo_rejected():
    m = np.array([-10.4, -10.4 + SX, 45.3, 45.3 + SY])
    n = np.arange(256) - 128
    img = render_peaks(P, m, np.random.default_rng(3)) + 0.4 * np.exp(-0.5 * ((n + 80) / 12.0) ** 2)
    for method in METHODS:
        r = estimate(img, P, method)
        assert r.valid and r.image_class == 0
        assert np.abs(r.peaks - m).max() < (1.0 if method == "peak" else 0.3)


def test_pairing_uses_signed_spacings():
    # candidates at the four peaks, shuffled amplitude: the mapping follows the spacings
    m = np.array([12.0, 12.0 + SX, -40.0, -40.0 + SY])
    pos = np.sort(m)[None]
    pair = classify(np.concatenate([pos, np.full((1, 4), np.nan)], axis=1),
                    np.array([[True] * 4 + [False] * 4]), P)
    got = pos[0][pair.slot[0]]
    assert np.allclose(got, m) and pair.image_class[0] == 0


def test_wrong_psi_gives_no_pairing():
    m = np.array([-30.4, -30.4 + SX, 25.3, 25.3 + SY])
    img = render_peaks(P, m, np.random.default_rng(3))
    r = estimate(img, P.replace(psi=-1.2), "nlsq")  # spacings 21.8 and -25.3 px: none fits
    assert not r.valid and r.reason == "no consistent pairing"
    assert np.all(np.isnan(r.sun_vector))
