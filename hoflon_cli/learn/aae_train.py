"""The AAE's training loops (docs/method.md §5.2): a lean loop and the module-call reference.

Both make the same three updates per mini-batch, in the same order, with the same random draws:
(1) a reconstruction step on encoder + decoder, (2) a discriminator step on prior samples and
detached codes, (3) a generator step on the encoder; then per epoch the mean losses, optionally
a validation MSE and early stopping. They give **bit-identical** weights and histories
(``tests/learn/test_training_paths.py`` checks both variants), so the choice is only about
speed:

- ``"modules"``, the reference: ``nn.Module`` calls and ``torch.optim.Adam(fused=True)``;
- ``"lean"`` (the default), ≈ 2× faster (``benchmarks/bench_train.py``). The GAN variant without
  batch-norm (the default "code" variant) runs without autograd: the kernels autograd would
  call, called directly (:mod:`~hoflon_cli.learn.aae_kernels`). Otherwise (batch-norm, WGAN-GP)
  autograd stays, and the layers are direct ``F.linear``/``torch.tanh``/... calls on the
  modules' own parameters, the discriminator's frozen copy detached views of its parameters
  instead of toggled ``requires_grad``. Both: Adam's fused kernel called directly (the
  ``torch._fused_adam_`` that ``Adam(fused=True)`` calls, with the same state), one encoder
  pass shared by the discriminator and generator steps where batch-norm does not forbid it (the
  encoder does not change between them; batch-norm's running statistics move with every pass),
  and the losses read once per epoch instead of three ``.item()`` calls per batch.

Training time goes almost entirely into torch's per-call overhead: the networks are tiny (≈ 3 000
multiply-adds per row), so the matrix kernels are a few percent of a step.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hoflon_cli.learn.aae_kernels import FusedAdam, batches, manual_epoch

if TYPE_CHECKING:
    import torch

    from hoflon_cli.learn.aae import AAEConfig
    from hoflon_cli.learn.critic import Progress

__all__ = [
    "Loop",
    "LOOPS",
    "train_networks",
    "initialise",
    "deterministic_cpu",
    "gan_discriminator_loss",
    "gan_generator_loss",
    "gradient_penalty",
]

Loop = Literal["lean", "modules"]
LOOPS = ("lean", "modules")
"""The training loops (both give the same weights)."""

_Forward = Callable[["torch.Tensor"], "torch.Tensor"]


def initialise(networks: torch.nn.Module, generator: torch.Generator) -> None:
    """Xavier-uniform weights and zero biases on every linear layer, drawn from ``generator``."""
    from torch import nn

    for module in networks.modules():
        if isinstance(module, nn.Linear):
            nn.init.xavier_uniform_(module.weight, generator=generator)
            nn.init.zeros_(module.bias)


@contextmanager
def deterministic_cpu(n_threads: int) -> Iterator[None]:
    """Fixed torch thread count and deterministic algorithms, restored on exit."""
    import torch

    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(max(1, n_threads))
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(deterministic)
        torch.set_num_threads(threads)


# ------------------------------------------------------------------------------------ losses


def gan_discriminator_loss(real_logits: torch.Tensor, fake_logits: torch.Tensor) -> torch.Tensor:
    """BCE(D(z_prior), 1) + BCE(D(enc(x)), 0), each a mean over its batch (D = sigmoid∘logits)."""
    import torch
    from torch.nn import functional

    return functional.binary_cross_entropy_with_logits(
        real_logits, torch.ones_like(real_logits)
    ) + functional.binary_cross_entropy_with_logits(fake_logits, torch.zeros_like(fake_logits))


def gan_generator_loss(fake_logits: torch.Tensor) -> torch.Tensor:
    """BCE(D(enc(x)), 1): the encoder tries to make its codes look like prior samples."""
    import torch
    from torch.nn import functional

    return functional.binary_cross_entropy_with_logits(fake_logits, torch.ones_like(fake_logits))


def gradient_penalty(
    critic: Callable[[torch.Tensor], torch.Tensor],
    real: torch.Tensor,
    fake: torch.Tensor,
    generator: torch.Generator,
) -> torch.Tensor:
    """E[(‖∇_ẑ D(ẑ)‖₂ − 1)²] at ẑ = ε·real + (1 − ε)·fake, ε ~ U(0, 1) per row."""
    import torch

    epsilon = torch.rand(real.shape[0], 1, generator=generator)
    mixed = (epsilon * real + (1 - epsilon) * fake).requires_grad_(True)
    (grad,) = torch.autograd.grad(critic(mixed).sum(), mixed, create_graph=True)
    return ((grad.norm(2, dim=1) - 1) ** 2).mean()


# ------------------------------------------------------------------------------ the loops


def train_networks(
    networks: torch.nn.ModuleDict,
    data: torch.Tensor,
    val_data: torch.Tensor | None,
    generator: torch.Generator,
    config: AAEConfig,
    adversary: str,
    progress: Progress | None = None,
    loop: Loop = "lean",
) -> dict[str, Any]:
    """Train the three networks in place on scaled rows; returns the loss history.

    Args:
        networks: ``encoder``, ``decoder`` and ``discriminator``, initialised.
        data: Scaled training rows (float32).
        val_data: Scaled validation rows for early stopping (used when ``patience > 0``).
        generator: The seeded generator of the shuffling, prior samples and interpolations.
        config: The training settings.
        adversary: "gan" or "wgan-gp" (the architecture's).
        progress: ``progress(epoch, recon_loss=, adv_loss=, disc_loss=[, val_loss=])``.
        loop: "lean" or "modules" (same results).

    Returns:
        ``recon_loss``/``adv_loss``/``disc_loss`` (per epoch), ``val_loss`` with early stopping,
        ``epochs_run`` and, when early stopping restored the best weights, ``best_epoch``.
    """
    if loop not in LOOPS:
        raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")
    wgan = adversary == "wgan-gp"
    make = _modules_epoch
    if loop == "lean":
        make = _lean_epoch if wgan or _batch_norm(networks) else manual_epoch
    run_epoch = make(networks, data, generator, config, wgan)
    return _epochs(networks, data, val_data, generator, config, run_epoch, progress)


def _epochs(
    networks: torch.nn.ModuleDict,
    data: torch.Tensor,
    val_data: torch.Tensor | None,
    generator: torch.Generator,
    config: AAEConfig,
    run_epoch: Callable[[torch.Tensor], tuple[np.ndarray, int]],
    progress: Progress | None,
) -> dict[str, Any]:
    """The epoch loop shared by both loops: shuffling, history, early stopping."""
    import torch
    from torch.nn import functional

    encoder, decoder = networks["encoder"], networks["decoder"]
    early_stopping = config.patience > 0 and val_data is not None
    history: dict[str, Any] = {"recon_loss": [], "adv_loss": [], "disc_loss": []}
    if early_stopping:
        history["val_loss"] = []
    best: tuple[float, int, dict[str, Any] | None] = (float("inf"), 0, None)
    for epoch in range(1, config.epochs + 1):
        networks.train()
        sums, n_batches = run_epoch(torch.randperm(data.shape[0], generator=generator))
        means = sums / max(n_batches, 1)
        fields = {"recon_loss": means[0], "adv_loss": means[1], "disc_loss": means[2]}
        for key, value in fields.items():
            history[key].append(float(value))
        if early_stopping and val_data is not None:
            networks.eval()
            with torch.inference_mode():
                val_loss = float(functional.mse_loss(decoder(encoder(val_data)), val_data).item())
            history["val_loss"].append(val_loss)
            fields["val_loss"] = val_loss
            if val_loss < best[0]:
                best = (val_loss, epoch, copy.deepcopy(networks.state_dict()))
        if progress is not None:
            progress(epoch, **{k: float(v) for k, v in fields.items()})
        if early_stopping and epoch - best[1] >= config.patience:
            break
    history["epochs_run"] = len(history["recon_loss"])
    if early_stopping and best[2] is not None:
        networks.load_state_dict(best[2])
        history["best_epoch"] = best[1]
    return history


def _batch_norm(networks: torch.nn.ModuleDict) -> bool:
    from torch import nn

    return any(isinstance(m, nn.BatchNorm1d) for m in networks["encoder"].modules())


# --------------------------------------------------------------------------- the reference


def _modules_epoch(
    networks: torch.nn.ModuleDict,
    data: torch.Tensor,
    generator: torch.Generator,
    config: AAEConfig,
    wgan: bool,
) -> Callable[[torch.Tensor], tuple[np.ndarray, int]]:
    """One epoch of the reference loop: module calls and ``torch.optim.Adam``."""
    import torch
    from torch.nn import functional

    encoder, decoder, critic = networks["encoder"], networks["decoder"], networks["discriminator"]
    betas = (config.adam_beta1, config.adam_beta2)
    # the fused CPU kernel is ~1.5x faster than the per-tensor loop and still deterministic
    opt_ae = torch.optim.Adam(
        [*encoder.parameters(), *decoder.parameters()],
        lr=config.learning_rate,
        betas=betas,
        fused=True,
    )
    opt_disc = torch.optim.Adam(
        critic.parameters(), lr=config.disc_learning_rate, betas=betas, fused=True
    )
    batch_norm = _batch_norm(networks)

    def run_epoch(order: torch.Tensor) -> tuple[np.ndarray, int]:
        sums = np.zeros(3)
        n_batches = 0
        for index in batches(order, config, batch_norm):
            x = data[index]
            # (1) reconstruction step on encoder + decoder
            opt_ae.zero_grad()
            recon = functional.mse_loss(decoder(encoder(x)), x)
            recon.backward()
            opt_ae.step()
            # (2) discriminator step: prior samples are real, detached codes fake
            opt_disc.zero_grad()
            with torch.no_grad():
                fake = encoder(x)
            real = torch.randn(len(index), config.latent_dim, generator=generator)
            if wgan:
                disc = (
                    critic(fake).mean()
                    - critic(real).mean()
                    + config.gradient_penalty * gradient_penalty(critic, real, fake, generator)
                )
            else:
                disc = gan_discriminator_loss(critic(real), critic(fake))
            disc.backward()
            opt_disc.step()
            # (3) generator step on the encoder (the decoder gets no gradient here)
            opt_ae.zero_grad()
            critic.requires_grad_(False)  # no discriminator gradients in this step
            scores = critic(encoder(x))
            adv = -scores.mean() if wgan else gan_generator_loss(scores)
            adv.backward()
            critic.requires_grad_(True)
            opt_ae.step()
            sums += (recon.item(), adv.item(), disc.item())
            n_batches += 1
        return sums, n_batches

    return run_epoch


# -------------------------------------------------------------------------------- the lean loop


def _functional(sequential: torch.nn.Sequential, frozen: bool = False) -> _Forward:
    """The forward pass of ``sequential`` (training mode) as direct functional calls.

    With ``frozen``, the linear layers use detached views of their parameters (they follow every
    update in place, and no gradient reaches them).
    """
    import torch
    from torch import nn

    steps: list[_Forward] = []
    for module in sequential:
        if isinstance(module, nn.Linear):
            w, b = module.weight, module.bias
            if frozen:
                w, b = w.detach(), b.detach()
            steps.append(lambda h, w=w, b=b: torch._C._nn.linear(h, w, b))
        elif isinstance(module, nn.Tanh):
            steps.append(torch.tanh)
        elif isinstance(module, nn.LeakyReLU):
            steps.append(lambda h, s=module.negative_slope: torch._C._nn.leaky_relu(h, s))
        elif isinstance(module, nn.BatchNorm1d):
            steps.append(lambda h, m=module: _batch_norm_step(m, h))
        else:
            raise TypeError(f"no functional form for {type(module).__name__}")

    def forward(h: torch.Tensor) -> torch.Tensor:
        for step in steps:
            h = step(h)
        return h

    return forward


def _batch_norm_step(module: torch.nn.BatchNorm1d, h: torch.Tensor) -> torch.Tensor:
    """``BatchNorm1d.forward`` in training mode (batch statistics, running statistics moved)."""
    from torch.nn import functional

    assert module.num_batches_tracked is not None
    module.num_batches_tracked.add_(1)
    return functional.batch_norm(
        h,
        module.running_mean,
        module.running_var,
        module.weight,
        module.bias,
        True,
        module.momentum if module.momentum is not None else 0.0,
        module.eps,
    )


def _lean_epoch(
    networks: torch.nn.ModuleDict,
    data: torch.Tensor,
    generator: torch.Generator,
    config: AAEConfig,
    wgan: bool,
) -> Callable[[torch.Tensor], tuple[np.ndarray, int]]:
    """One epoch of the lean loop (module docstring); the same updates as the reference."""
    import torch

    betas = (config.adam_beta1, config.adam_beta2)
    opt_ae = FusedAdam(
        [list(networks["encoder"].parameters()), list(networks["decoder"].parameters())],
        config.learning_rate,
        betas,
    )
    opt_disc = FusedAdam(
        [list(networks["discriminator"].parameters())], config.disc_learning_rate, betas
    )
    encoder, decoder = _functional(networks["encoder"]), _functional(networks["decoder"])
    critic = _functional(networks["discriminator"])
    frozen_critic = _functional(networks["discriminator"], frozen=True)
    batch_norm = _batch_norm(networks)

    targets: dict[tuple[int, float], torch.Tensor] = {}

    def bce(logits: torch.Tensor, value: float) -> torch.Tensor:
        """``functional.binary_cross_entropy_with_logits`` against a constant, mean reduced."""
        key = (len(logits), value)
        if key not in targets:
            targets[key] = torch.full_like(logits, value)
        return torch.binary_cross_entropy_with_logits(logits, targets[key], None, None, 1)

    def run_epoch(order: torch.Tensor) -> tuple[np.ndarray, int]:
        losses = []
        for index in batches(order, config, batch_norm):
            x = torch.index_select(data, 0, index)
            recon = torch._C._nn.mse_loss(decoder(encoder(x)), x, 1)  # functional.mse_loss
            recon.backward()
            opt_ae.step()
            if batch_norm:  # each pass moves the running statistics: pass twice, as the reference
                with torch.no_grad():
                    fake = encoder(x)
                codes = None
            else:
                codes = encoder(x)
                fake = codes.detach()
            real = torch.randn(len(index), config.latent_dim, generator=generator)
            if wgan:
                disc = (
                    critic(fake).mean()
                    - critic(real).mean()
                    + config.gradient_penalty * gradient_penalty(critic, real, fake, generator)
                )
            else:  # gan_discriminator_loss
                disc = bce(critic(real), 1.0) + bce(critic(fake), 0.0)
            disc.backward()
            opt_disc.step()
            scores = frozen_critic(encoder(x) if codes is None else codes)
            adv = -scores.mean() if wgan else bce(scores, 1.0)  # gan_generator_loss
            adv.backward()
            opt_ae.step(blocks=1)  # the encoder only: the decoder has no gradient in this step
            losses.append((recon, adv, disc))
        sums = np.zeros(3)
        if losses:
            with torch.no_grad():
                values = torch.stack([torch.stack(triple) for triple in losses]).tolist()
            for triple in values:
                sums += triple
        return sums, len(losses)

    return run_epoch
