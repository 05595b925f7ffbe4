"""Style transfer into the simulator's look ("style-transferred data", paper III-C).

Two published, weight-free methods:

- Reinhard colour transfer (Reinhard et al. 2001), here in CIE Lab with OpenCV: every Lab channel of the
  source is shifted and scaled so that its mean and standard deviation match a reference image's, or the
  pooled statistics of a reference set (:class:`LabStatistics`).
- Fourier Domain Adaptation (FDA, Yang & Soatto, CVPR 2020): the low-frequency part of the source's amplitude
  spectrum, a centred square of half-width ``floor(beta * min(H, W))`` around DC, is replaced by the
  reference's; the source's phase and its amplitude outside that window are kept, so edges and textures
  (high frequencies) survive while the global colour and illumination follow the reference.

Both are used to bring external datasets into the simulator's style (:mod:`mvfm.perception.external`) and as
style augmentation between rendering styles of the simulator (:class:`StyleAugmentation`, applied to
training frames with frames from other rooms as references).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

STYLE_METHODS = ("none", "reinhard", "fda")


def _check_rgb(image: np.ndarray, what: str) -> np.ndarray:
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{what} must be an (H, W, 3) uint8 RGB image, got shape {image.shape} {image.dtype}")
    return image


def rgb_to_lab(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> float32 CIE Lab (L in 0..100, a and b about -128..127), OpenCV's conversion."""
    return cv2.cvtColor(_check_rgb(image, "image").astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)


def lab_to_rgb(lab: np.ndarray) -> np.ndarray:
    """float32 Lab -> (H, W, 3) uint8 RGB, clipped to the displayable gamut and rounded."""
    rgb = cv2.cvtColor(lab.astype(np.float32), cv2.COLOR_LAB2RGB)
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class LabStatistics:
    """Per-channel mean and standard deviation of Lab pixels (float Lab units, see :func:`rgb_to_lab`)."""

    mean: tuple[float, float, float]
    std: tuple[float, float, float]

    @classmethod
    def of_images(cls, images: Iterable[np.ndarray]) -> LabStatistics:
        """Pooled statistics of every pixel of a reference set (one image is a set of one)."""
        count = 0
        total = np.zeros(3, np.float64)
        total_sq = np.zeros(3, np.float64)
        for image in images:
            lab = rgb_to_lab(image).reshape(-1, 3).astype(np.float64)
            count += len(lab)
            total += lab.sum(0)
            total_sq += (lab**2).sum(0)
        if count == 0:
            raise ValueError("the reference set for Lab statistics is empty; give at least one image")
        mean = total / count
        std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0))
        return cls((float(mean[0]), float(mean[1]), float(mean[2])), (float(std[0]), float(std[1]), float(std[2])))


def reinhard_transfer(source: np.ndarray, reference: np.ndarray | LabStatistics) -> np.ndarray:
    """Reinhard colour transfer: match the source's Lab per-channel mean/std to the reference's.

    Args:
        source: (H, W, 3) uint8 RGB image.
        reference: an RGB image, or the :class:`LabStatistics` of a reference set.

    Returns:
        (H, W, 3) uint8 RGB image.
    """
    stats = reference if isinstance(reference, LabStatistics) else LabStatistics.of_images([reference])
    lab = rgb_to_lab(source)
    src_mean = lab.reshape(-1, 3).mean(0)
    src_std = lab.reshape(-1, 3).std(0)
    # A flat source channel has no spread to scale; it is only shifted (guard against division by zero).
    scale = np.asarray(stats.std) / np.maximum(src_std, 1e-6)
    out = (lab - src_mean) * scale + np.asarray(stats.mean)
    return lab_to_rgb(out.astype(np.float32))


def fda_window(height: int, width: int, beta: float) -> np.ndarray:
    """Boolean mask over the *fftshift-ed* spectrum: the centred low-frequency square FDA swaps.

    Its half-width is ``b = floor(beta * min(H, W))`` (Yang & Soatto 2020), i.e. rows ``H//2-b .. H//2+b`` and
    columns ``W//2-b .. W//2+b``; the square is symmetric about DC, so the swapped spectrum stays Hermitian
    and the inverse transform is real.
    """
    if not 0.0 <= beta <= 0.5:
        raise ValueError(f"FDA beta must be in [0, 0.5] (fraction of the image size; the paper uses 0.01-0.09), "
                         f"got {beta}")
    b = int(np.floor(beta * min(height, width)))
    mask = np.zeros((height, width), bool)
    ch, cw = height // 2, width // 2
    mask[max(ch - b, 0) : ch + b + 1, max(cw - b, 0) : cw + b + 1] = True
    return mask


def amplitude_spectrum(images: Sequence[np.ndarray]) -> np.ndarray:
    """Mean fftshift-ed amplitude spectrum (H, W, 3) of equally sized RGB images (a reference set for FDA)."""
    if len(images) == 0:
        raise ValueError("the reference set for FDA is empty; give at least one image")
    shape = images[0].shape
    total = np.zeros(shape, np.float64)
    for image in images:
        if image.shape != shape:
            raise ValueError(f"FDA references must share one size, got {image.shape} and {shape}; resize first")
        total += np.abs(np.fft.fftshift(np.fft.fft2(image.astype(np.float64), axes=(0, 1)), axes=(0, 1)))
    return total / len(images)


def fda_transfer(
    source: np.ndarray, reference: np.ndarray, beta: float = 0.05, *, reference_is_amplitude: bool = False,
    as_float: bool = False,
) -> np.ndarray:
    """Fourier Domain Adaptation: swap the low-frequency amplitude of ``source`` for the reference's.

    Args:
        source: (H, W, 3) uint8 RGB image.
        reference: an RGB image of the same size, or (with ``reference_is_amplitude``) a mean fftshift-ed
            amplitude spectrum from :func:`amplitude_spectrum`.
        beta: half-width of the swapped square as a fraction of ``min(H, W)``.
        as_float: return the unclipped float64 result (for analysis) instead of uint8.
    """
    _check_rgb(source, "FDA source")
    h, w, _ = source.shape
    if reference_is_amplitude:
        ref_amp = reference
    else:
        _check_rgb(reference, "FDA reference")
        if reference.shape != source.shape:
            reference = cv2.resize(reference, (w, h), interpolation=cv2.INTER_AREA)
        ref_amp = amplitude_spectrum([reference])
    if ref_amp.shape != source.shape:
        raise ValueError(f"FDA reference spectrum has shape {ref_amp.shape}, the source {source.shape}")
    spectrum = np.fft.fftshift(np.fft.fft2(source.astype(np.float64), axes=(0, 1)), axes=(0, 1))
    amplitude, phase = np.abs(spectrum), np.angle(spectrum)
    window = fda_window(h, w, beta)
    amplitude[window] = ref_amp[window]
    mixed = np.fft.ifftshift(amplitude * np.exp(1j * phase), axes=(0, 1))
    out = np.real(np.fft.ifft2(mixed, axes=(0, 1)))
    if as_float:
        return out
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class StyleTransfer:
    """A configured style transfer towards a reference set: ``transfer(image) -> image``.

    Args:
        method: ``"none"``, ``"reinhard"`` or ``"fda"``.
        references: RGB images that define the target style (e.g. simulator frames).
        fda_beta: FDA window half-width fraction.
        frame_size_px: FDA references are resized to this square size (sources must match it).
    """

    def __init__(
        self, method: str, references: Sequence[np.ndarray], fda_beta: float = 0.05, frame_size_px: int | None = None
    ) -> None:
        if method not in STYLE_METHODS:
            raise ValueError(f"unknown style transfer {method!r}; choose from {', '.join(STYLE_METHODS)}")
        self.method = method
        self.fda_beta = fda_beta
        if method == "reinhard":
            self.stats = LabStatistics.of_images(references)
        elif method == "fda":
            if frame_size_px is not None:
                references = [cv2.resize(r, (frame_size_px, frame_size_px), interpolation=cv2.INTER_AREA)
                              for r in references]
            self.amplitude = amplitude_spectrum(references)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if self.method == "reinhard":
            return reinhard_transfer(image, self.stats)
        if self.method == "fda":
            return fda_transfer(image, self.amplitude, self.fda_beta, reference_is_amplitude=True)
        return image


class StyleAugmentation:
    """Style augmentation between rendering styles of the simulator.

    Each call restyles a training frame, with probability ``probability``, towards another frame drawn from the
    same training set (another room, arrangement and lighting, hence another rendering style).

    Args:
        method: ``"reinhard"`` or ``"fda"`` (``"none"`` disables it).
        probability: chance that a frame is restyled.
        fda_beta: FDA window half-width fraction.
    """

    def __init__(self, method: str, probability: float = 0.5, fda_beta: float = 0.05) -> None:
        if method not in STYLE_METHODS:
            raise ValueError(f"unknown style augmentation {method!r}; choose from {', '.join(STYLE_METHODS)}")
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"style augmentation probability must be in [0, 1], got {probability}")
        self.method = method
        self.probability = probability
        self.fda_beta = fda_beta

    def __call__(self, image: np.ndarray, reference: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if self.method == "none" or rng.random() >= self.probability:
            return image
        if self.method == "reinhard":
            return reinhard_transfer(image, reference)
        return fda_transfer(image, reference, self.fda_beta)
