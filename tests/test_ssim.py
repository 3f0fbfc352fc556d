"""Properties of SSIM′ (paper §III-B, eqs. 9–17 and the supplement's proofs of eqs. 13–15)."""

import pytest
import torch

from indoordepth.model.losses import photometric_error, ssim


def _image_pair(seed: int = 0, shape: tuple[int, ...] = (2, 3, 24, 32)) -> tuple[torch.Tensor, torch.Tensor]:
    """A structured image and a noisy, brightness-shifted copy, plus pure noise pixels, in [0, 1]."""
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(shape, generator=generator, dtype=torch.float64)
    y = (0.8 * x + 0.1 + 0.1 * torch.randn(shape, generator=generator, dtype=torch.float64)).clamp(0, 1)
    y[..., :8] = torch.rand(y[..., :8].shape, generator=generator, dtype=torch.float64)
    return x, y


@pytest.mark.parametrize("k", [1.0, 5.0])
def test_ssim_prime_is_symmetric(k: float) -> None:
    x, y = _image_pair()
    torch.testing.assert_close(ssim(x, y, k), ssim(y, x, k), rtol=0, atol=1e-12)


@pytest.mark.parametrize("k", [1.0, 2.0, 5.0, 10.0])
def test_ssim_prime_is_at_most_one(k: float) -> None:
    x, y = _image_pair(seed=1)
    assert ssim(x, y, k).max() <= 1.0
    assert ssim(x, x, k).max() <= 1.0


@pytest.mark.parametrize("k", [1.0, 5.0])
def test_ssim_prime_is_one_exactly_where_the_windows_agree(k: float) -> None:
    x, _ = _image_pair(seed=2)
    assert torch.equal(ssim(x, x, k), torch.ones_like(x))
    y = x.clone()
    y[0, 1, 10, 12] += 0.05  # interior pixel: only the 3×3 windows around it see the change
    index = ssim(x, y, k)
    touched = torch.zeros_like(x, dtype=torch.bool)
    touched[0, 1, 9:12, 11:14] = True
    assert (index[touched] < 1.0).all()
    assert torch.equal(index[~touched], torch.ones_like(index[~touched]))


@pytest.mark.parametrize("k", [2.0, 5.0, 255.0])
def test_ssim_of_scaled_images_with_scaled_constants_equals_ssim(k: float) -> None:
    """Eq. 13: SSIM(kx, ky) with C1 = (M1·kL)², C2 = (M2·kL)² is SSIM(x, y)."""
    x, y = _image_pair(seed=3)
    torch.testing.assert_close(ssim(k * x, k * y, dynamic_range=k), ssim(x, y), rtol=1e-9, atol=1e-12)


def test_ssim_prime_is_ssim_of_scaled_images_with_unscaled_constants() -> None:
    """Eq. 11–12 and Table I: SSIM′_k(x, y) uses k·x, k·y but C1, C2 of the unscaled range."""
    x, y = _image_pair(seed=4)
    torch.testing.assert_close(ssim(x, y, 5.0), ssim(5.0 * x, 5.0 * y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [1.5, 5.0, 20.0])
def test_ssim_prime_never_exceeds_ssim(k: float) -> None:
    """Eq. 14, on images in [0, 1]; equality only where the windows are equal."""
    x, y = _image_pair(seed=5)
    prime, plain = ssim(x, y, k), ssim(x, y)
    assert (prime <= plain + 1e-12).all()
    assert (prime < plain).float().mean() > 0.99


def test_ssim_prime_with_larger_k_is_never_above() -> None:
    """Eq. 15: SSIM′_k1 ≤ SSIM′_k2 for k1 > k2 > 1."""
    x, y = _image_pair(seed=6)
    indices = [ssim(x, y, k) for k in (1.0, 1.5, 2.0, 5.0, 10.0, 50.0)]
    for larger_k, smaller_k in zip(indices[1:], indices[:-1], strict=True):
        assert (larger_k <= smaller_k + 1e-12).all()


def test_ssim_prime_discriminates_noise_on_a_flat_patch_more_than_ssim() -> None:
    """§III-B: on low texture SSIM stays near 1 (no gradient); SSIM′ with k = 5 does not."""
    generator = torch.Generator().manual_seed(7)
    flat = torch.full((1, 3, 32, 32), 0.5, dtype=torch.float64)
    x = flat + 0.01 * torch.randn(flat.shape, generator=generator, dtype=torch.float64)
    y = flat + 0.01 * torch.randn(flat.shape, generator=generator, dtype=torch.float64)
    dissimilarity_plain = (1 - ssim(x, y)).mean()
    dissimilarity_prime = (1 - ssim(x, y, 5.0)).mean()
    assert dissimilarity_plain < 0.3
    assert dissimilarity_prime > 3 * dissimilarity_plain


def test_photometric_error_of_constant_images_matches_the_closed_form() -> None:
    """Eq. 17 on constant images: σ = 0 so cs′ = 1 and l′ = (2k²ab + C1)/(k²(a² + b²) + C1)."""
    a, b, k, alpha = 0.3, 0.5, 5.0, 0.85
    pred = torch.full((2, 3, 8, 10), a, dtype=torch.float64)
    target = torch.full((2, 3, 8, 10), b, dtype=torch.float64)
    luminance = (2 * k * k * a * b + 0.01**2) / (k * k * (a * a + b * b) + 0.01**2)
    expected = alpha * (1 - luminance) / 2 + (1 - alpha) * abs(a - b)
    error = photometric_error(pred, target, k, alpha)
    assert error.shape == (2, 1, 8, 10)
    torch.testing.assert_close(error, torch.full_like(error, expected), rtol=1e-12, atol=1e-12)


def test_photometric_error_is_zero_for_identical_images_and_bounded() -> None:
    x, y = _image_pair(seed=8)
    assert photometric_error(x, x).abs().max() < 1e-12
    error = photometric_error(x, y)
    assert error.min() >= 0 and error.max() <= 1


def test_ssim_rejects_bad_arguments() -> None:
    x, y = _image_pair()
    with pytest.raises(ValueError, match="k must be positive"):
        ssim(x, y, 0.0)
    with pytest.raises(ValueError, match=r"\(B, C, H, W\)"):
        ssim(x, y[:, :2])
    with pytest.raises(ValueError, match="alpha"):
        photometric_error(x, y, alpha=1.5)
