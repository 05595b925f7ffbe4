"""Reinhard matches the reference's Lab statistics; FDA swaps only the low-frequency amplitude."""

import cv2
import numpy as np
import pytest

from mvfm.perception.style import (
    LabStatistics,
    StyleAugmentation,
    StyleTransfer,
    amplitude_spectrum,
    fda_transfer,
    fda_window,
    reinhard_transfer,
    rgb_to_lab,
)


def textured(seed: int, base_rgb, size: int = 64) -> np.ndarray:
    """A smooth random texture around ``base_rgb`` (unsaturated, so colour transfer stays in gamut)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (size, size, 3)).astype(np.float32), (0, 0), 3)
    return np.clip(noise / noise.std() * 22 + np.asarray(base_rgb), 0, 255).astype(np.uint8)


def lab_stats(image):
    lab = rgb_to_lab(image).reshape(-1, 3)
    return lab.mean(0), lab.std(0)


def spectrum(image):
    return np.fft.fftshift(np.fft.fft2(image.astype(np.float64), axes=(0, 1)), axes=(0, 1))


# Tolerance 1.0 Lab unit (L: 0..100 scale, i.e. 2.55 on OpenCV's 8-bit 0..255 L scale). The transfer is exact in
# float Lab; the only error is rounding the result to uint8 RGB (+-0.5/255 per channel, about 0.2 Lab units) and
# a few gamut-clipped pixels. The source-reference gap is 10-60 units, so the test fails without the transfer.
TOLERANCE_LAB = 1.0


def test_reinhard_matches_reference_lab_mean_and_std():
    source, reference = textured(1, (60, 90, 140)), textured(2, (180, 140, 90))
    out = reinhard_transfer(source, reference)
    (m_out, s_out), (m_ref, s_ref), (m_src, _) = lab_stats(out), lab_stats(reference), lab_stats(source)
    assert np.abs(m_src - m_ref).max() > 10 * TOLERANCE_LAB  # the test can fail
    np.testing.assert_allclose(m_out, m_ref, atol=TOLERANCE_LAB)
    np.testing.assert_allclose(s_out, s_ref, atol=TOLERANCE_LAB)
    assert out.shape == source.shape and out.dtype == np.uint8


def test_reinhard_towards_a_reference_set_uses_pooled_statistics():
    refs = [textured(3, (170, 120, 80)), textured(4, (150, 150, 100))]
    stats = LabStatistics.of_images(refs)
    pooled = np.concatenate([rgb_to_lab(r).reshape(-1, 3) for r in refs])
    np.testing.assert_allclose(stats.mean, pooled.mean(0), atol=1e-3)
    np.testing.assert_allclose(stats.std, pooled.std(0), atol=1e-3)
    out = StyleTransfer("reinhard", refs)(textured(5, (50, 70, 160)))
    m_out, s_out = lab_stats(out)
    np.testing.assert_allclose(m_out, stats.mean, atol=TOLERANCE_LAB)
    np.testing.assert_allclose(s_out, stats.std, atol=TOLERANCE_LAB)


@pytest.mark.parametrize("beta", [0.02, 0.05, 0.1])
def test_fda_swaps_low_frequency_amplitude_and_keeps_phase_and_high_frequencies(beta):
    source, reference = textured(6, (60, 90, 140)), textured(7, (190, 150, 70))
    out = fda_transfer(source, reference, beta, as_float=True)
    s_out, s_src, s_ref = spectrum(out), spectrum(source), spectrum(reference)
    window = fda_window(64, 64, beta)
    b = int(np.floor(beta * 64))
    assert window.sum() == (2 * b + 1) ** 2
    assert np.abs(np.imag(np.fft.ifft2(np.fft.ifftshift(s_out, axes=(0, 1)), axes=(0, 1)))).max() < 1e-9
    scale = np.abs(s_src).max()
    # outside the window: the source's amplitude; inside: the reference's (which differs from the source's)
    np.testing.assert_allclose(np.abs(s_out)[~window], np.abs(s_src)[~window], atol=1e-9 * scale)
    np.testing.assert_allclose(np.abs(s_out)[window], np.abs(s_ref)[window], atol=1e-9 * scale)
    assert np.abs(np.abs(s_src)[window] - np.abs(s_ref)[window]).max() > 1e3
    # phase everywhere (where the amplitude is not ~0): the source's
    significant = np.abs(s_out) > 1e-6 * scale
    phase_gap = np.abs(np.angle(s_out[significant] / s_src[significant]))
    assert phase_gap.max() < 1e-6


def test_fda_uint8_output_moves_mean_colour_to_reference_but_keeps_edges():
    source, reference = textured(8, (60, 90, 140)), textured(9, (190, 150, 70))
    out = fda_transfer(source, reference, 0.05)
    assert out.dtype == np.uint8
    np.testing.assert_allclose(out.reshape(-1, 3).mean(0), reference.reshape(-1, 3).mean(0), atol=2.0)
    # High-pass detail (image minus a sigma-2 blur) survives uint8 rounding; the reference's detail is unrelated.
    high = [x.astype(np.float64) - cv2.GaussianBlur(x.astype(np.float64), (0, 0), 2) for x in (out, source, reference)]
    assert np.corrcoef(high[0].ravel(), high[1].ravel())[0, 1] > 0.9
    assert abs(np.corrcoef(high[2].ravel(), high[1].ravel())[0, 1]) < 0.3


def test_fda_against_a_reference_set_amplitude():
    refs = [textured(10, (190, 150, 70)), textured(11, (170, 160, 90))]
    amp = amplitude_spectrum(refs)
    out = fda_transfer(textured(12, (40, 60, 120)), amp, 0.05, reference_is_amplitude=True, as_float=True)
    window = fda_window(64, 64, 0.05)
    np.testing.assert_allclose(np.abs(spectrum(out))[window], amp[window], rtol=1e-9, atol=1e-6)


def test_style_augmentation_probability_and_bad_values():
    rng = np.random.default_rng(0)
    image, ref = textured(13, (60, 90, 140)), textured(14, (190, 150, 70))
    never = StyleAugmentation("reinhard", probability=0.0)
    assert np.array_equal(never(image, ref, rng), image)
    always = StyleAugmentation("fda", probability=1.0, fda_beta=0.05)
    assert not np.array_equal(always(image, ref, rng), image)
    with pytest.raises(ValueError, match="reinhard, fda"):
        StyleAugmentation("cyclegan")
    with pytest.raises(ValueError, match="beta"):
        fda_window(64, 64, 0.8)
