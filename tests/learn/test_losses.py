"""Loss and weight functions of IQL and the AAE, with numbers worked by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hoflon_cli.learn.aae import gan_discriminator_loss, gan_generator_loss, gradient_penalty
from hoflon_cli.learn.iql import awr_weights, expectile_loss, expectile_weights


def test_expectile_weights() -> None:
    # tau where the residual is >= 0 (zero included), 1 - tau below
    np.testing.assert_allclose(expectile_weights(np.array([-2.0, 0.0, 3.0]), 0.9), [0.1, 0.9, 0.9])
    np.testing.assert_allclose(expectile_weights(np.array([-1e-12, 1e-12]), 0.7), [0.3, 0.7])


def test_expectile_loss_by_hand() -> None:
    # u = [-2, 0, 3], tau = 0.9: mean(0.1*4, 0, 0.9*9) = 8.5/3
    assert expectile_loss(np.array([-2.0, 0.0, 3.0]), 0.9) == pytest.approx(8.5 / 3)
    # tau = 0.5 is half the mean squared error
    assert expectile_loss(np.array([1.0, -3.0]), 0.5) == pytest.approx(0.5 * 5.0)


def test_irls_reaches_the_expectile_of_two_points() -> None:
    # y = [0, 10], tau = 0.9: 0.9*(10 - m) = 0.1*(m - 0)  ->  m = 9.
    # IRLS from the mean m = 5: weights [0.1, 0.9] -> weighted mean 9, then a fixed point.
    y = np.array([0.0, 10.0])
    m = y.mean()
    for _ in range(3):
        w = expectile_weights(y - m, 0.9)
        m = float(np.sum(w * y) / np.sum(w))
    assert m == pytest.approx(9.0)
    # the expectile minimises the expectile loss
    assert expectile_loss(y - 9.0, 0.9) < min(
        expectile_loss(y - 8.9, 0.9), expectile_loss(y - 9.1, 0.9)
    )


def test_awr_weights_by_hand() -> None:
    # beta = 12: exp(0) = 1, exp(1) = e, exp(-1) = 1/e, exp(10) -> capped at w_max = 50
    weights = awr_weights(np.array([0.0, 12.0, -12.0, 120.0]), beta=12.0, w_max=50.0)
    np.testing.assert_allclose(weights, [1.0, math.e, 1.0 / math.e, 50.0])


def test_awr_clip_applies_to_a_over_beta_before_the_exponential() -> None:
    # beta = 1e-3: A/beta = [50, -50, 1] -> clipped to [10, -10, 1]
    advantage = np.array([0.05, -0.05, 0.001])
    weights = awr_weights(advantage, beta=1e-3, w_max=1e6, clip=10.0)
    np.testing.assert_allclose(weights, [math.exp(10), math.exp(-10), math.e])
    # without the clip the first weight hits w_max and the second underflows towards 0
    raw = awr_weights(advantage, beta=1e-3, w_max=1e6)
    np.testing.assert_allclose(raw, [1e6, math.exp(-50), math.e])


def test_awr_overflow_is_capped_silently() -> None:
    with np.errstate(all="raise"):
        np.testing.assert_array_equal(awr_weights(np.array([1e6]), beta=1e-3, w_max=50.0), [50.0])
    with pytest.raises(ValueError, match="beta"):
        awr_weights(np.array([1.0]), beta=0.0, w_max=50.0)


def test_gan_losses_at_an_undecided_discriminator() -> None:
    # D = sigmoid(0) = 1/2: BCE(1/2, 1) = BCE(1/2, 0) = ln 2
    zeros = torch.zeros(5, 1)
    assert gan_discriminator_loss(zeros, zeros).item() == pytest.approx(2 * math.log(2))
    assert gan_generator_loss(zeros).item() == pytest.approx(math.log(2))
    # a confident, correct discriminator: logits +20 for real, -20 for fake -> loss ~ 0
    assert gan_discriminator_loss(torch.full((3, 1), 20.0), torch.full((3, 1), -20.0)).item() < 1e-8


def test_gradient_penalty_of_a_linear_critic() -> None:
    # D(z) = w.z with |w| = 2 has gradient norm 2 everywhere: penalty (2 - 1)^2 = 1
    critic = torch.nn.Linear(4, 1, bias=False)
    with torch.no_grad():
        critic.weight.copy_(torch.tensor([[2.0, 0.0, 0.0, 0.0]]))
    generator = torch.Generator().manual_seed(0)
    penalty = gradient_penalty(critic, torch.randn(8, 4), torch.randn(8, 4), generator)
    assert penalty.item() == pytest.approx(1.0)
