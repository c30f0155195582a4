"""The AAE's GAN training step without autograd: the kernels autograd would call, called directly.

Part of the lean training loop of :mod:`~hoflon_cli.learn.aae_train` (which picks it for the
GAN variant without batch-norm, the default "code" variant): autograd's graph bookkeeping is
most of what is left of a mini-batch's cost once the module calls are gone, and the gradients
of three small dense networks are a few dozen kernel calls. Logged with a
``TorchDispatchMode``, the ops autograd runs for these losses are ``mm``, ``sum``,
``tanh_backward``, ``leaky_relu_backward``, ``mse_loss_backward`` and BCE-with-logits'
``sigmoid``/``sub``/``div_``; :func:`manual_epoch` calls exactly those on the same operands in
the same layouts, so the weights are the reference loop's bit for bit
(``tests/learn/test_training_paths.py``). Also here: Adam's fused kernel without the optimizer
(:class:`FusedAdam`) and the epoch's mini-batches (:func:`batches`), shared by both lean loops.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

    from hoflon_cli.learn.aae import AAEConfig

__all__ = ["FusedAdam", "batches", "manual_epoch"]


def batches(order: torch.Tensor, config: AAEConfig, batch_norm: bool) -> list[torch.Tensor]:
    """The mini-batch row indices of one epoch (batch-norm cannot train on a single row)."""
    batches = [order[s : s + config.batch_size] for s in range(0, len(order), config.batch_size)]
    return [index for index in batches if not (batch_norm and len(index) < 2)]


class FusedAdam:
    """Adam as ``torch.optim.Adam(fused=True)`` computes it, without the optimizer's wrapping.

    The same state (zero moments; a float32 step count per parameter) and the same kernel. The
    parameters come in blocks that are always updated together (the encoder, the decoder), so
    the parameters of a block share one step counter, which the kernel only reads; ``step(k)``
    updates the first ``k`` blocks, as ``Adam.step`` does when only they have gradients.
    """

    def __init__(
        self, blocks: list[list[torch.Tensor]], lr: float, betas: tuple[float, float]
    ) -> None:
        import torch

        self.lr, self.beta1, self.beta2 = lr, betas[0], betas[1]
        self.counters = [torch.zeros((), dtype=torch.float32) for _ in blocks]
        params = [p for block in blocks for p in block]
        exp_avgs = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        exp_avg_sqs = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in params]
        steps = [c for block, c in zip(blocks, self.counters, strict=True) for _ in block]
        ends = np.cumsum([len(block) for block in blocks])
        self._groups = [(params[:e], exp_avgs[:e], exp_avg_sqs[:e], steps[:e]) for e in ends]
        self.n_blocks = len(blocks)

    def step(self, grads: list[torch.Tensor] | None = None, blocks: int | None = None) -> None:
        """Update the first ``blocks`` blocks (all by default) with ``grads`` (default ``.grad``,
        then cleared as ``zero_grad()`` does)."""
        import torch

        k = self.n_blocks if blocks is None else blocks
        params, exp_avgs, exp_avg_sqs, steps = self._groups[k - 1]
        clear = grads is None
        if grads is None:
            grads = [p.grad for p in params]
        with torch.no_grad():
            for counter in self.counters[:k]:
                counter.add_(1)
            torch._fused_adam_(
                params,
                grads,
                exp_avgs,
                exp_avg_sqs,
                [],
                steps,
                amsgrad=False,
                lr=self.lr,
                beta1=self.beta1,
                beta2=self.beta2,
                weight_decay=0.0,
                eps=1e-8,
                maximize=False,
                grad_scale=None,
                found_inf=None,
            )
        if clear:
            for p in params:
                p.grad = None


_Dense = tuple[Any, Any, "str | None", float]
"""(weight, bias, activation after the layer or None, LeakyReLU slope) of one linear layer."""


def _dense(sequential: torch.nn.Sequential) -> list[_Dense]:
    """The linear layers of ``sequential`` (detached views) with the activation after each."""
    from torch import nn

    layers: list[list[Any]] = []
    for module in sequential:
        if isinstance(module, nn.Linear):
            layers.append([module.weight.detach(), module.bias.detach(), None, 0.0])
        elif isinstance(module, nn.Tanh | nn.LeakyReLU) and layers and layers[-1][2] is None:
            layers[-1][2] = "tanh" if isinstance(module, nn.Tanh) else "leaky_relu"
            layers[-1][3] = float(getattr(module, "negative_slope", 0.0))
        else:
            raise TypeError(f"no manual gradient for {type(module).__name__} here")
    return [(w, b, act, slope) for w, b, act, slope in layers]


def _dense_forward(layers: list[_Dense], h: torch.Tensor) -> tuple[torch.Tensor, list[tuple]]:
    """Output of ``layers`` and what their gradients need: (input, tanh output or pre-activation)."""
    import torch

    saved = []
    for w, b, act, slope in layers:
        z = torch._C._nn.linear(h, w, b)
        if act == "tanh":
            out = torch.tanh(z)
            saved.append((h, out))  # tanh_backward takes the output
        elif act == "leaky_relu":
            out = torch._C._nn.leaky_relu(z, slope)
            saved.append((h, z))  # leaky_relu_backward takes the input
        else:
            out = z
            saved.append((h, None))
        h = out
    return h, saved


def _dense_backward(
    layers: list[_Dense],
    saved: list[tuple],
    grad: torch.Tensor,
    *,
    weights: bool = True,
    input_grad: bool = True,
) -> tuple[list[torch.Tensor], torch.Tensor | None]:
    """(parameter gradients in ``parameters()`` order, gradient of the input) of ``layers``.

    The ops autograd runs for ``linear`` (AddmmBackward0: ``mm(g, W)``, ``mm(g.t(), h)``, the
    bias as ``sum(g, [0], keepdim=True)``), ``tanh_backward`` and ``leaky_relu_backward``, on
    the same operands in the same layouts, hence the same values.
    """
    import torch

    aten = torch.ops.aten
    grads: list[torch.Tensor] = []
    g: torch.Tensor | None = grad
    for i in range(len(layers) - 1, -1, -1):
        w, b, act, slope = layers[i]
        h, kept = saved[i]
        assert g is not None
        if act == "tanh":
            g = aten.tanh_backward.default(g, kept)
        elif act == "leaky_relu":
            g = aten.leaky_relu_backward.default(g, kept, slope, False)
        if weights:
            grads.append(torch.sum(g, 0))  # = sum(g, [0], keepdim=True).view(-1)
            grads.append(torch.mm(g.t(), h))
        g = torch.mm(g, w) if i > 0 or input_grad else None
    grads.reverse()
    return grads, g


def manual_epoch(
    networks: torch.nn.ModuleDict,
    data: torch.Tensor,
    generator: torch.Generator,
    config: AAEConfig,
    wgan: bool,
) -> Callable[[torch.Tensor], tuple[np.ndarray, int]]:
    """One epoch of the GAN variant without autograd: the gradients autograd would compute.

    The ops autograd records and replays for the three losses (see :func:`_dense_backward`;
    ``mse_loss_backward``; BCE-with-logits' ``(sigmoid(z) − t)/n``, its factor of the incoming
    gradient 1.0 left out as it is exact), called directly; the discriminator's two branches are
    summed as autograd's input buffer sums them (two terms: either order gives the same sum).
    """
    import torch

    aten = torch.ops.aten
    assert not wgan
    encoder, decoder = _dense(networks["encoder"]), _dense(networks["decoder"])
    critic = _dense(networks["discriminator"])
    betas = (config.adam_beta1, config.adam_beta2)
    opt_ae = FusedAdam(
        [list(networks["encoder"].parameters()), list(networks["decoder"].parameters())],
        config.learning_rate,
        betas,
    )
    opt_disc = FusedAdam(
        [list(networks["discriminator"].parameters())], config.disc_learning_rate, betas
    )
    one = torch.ones(())  # the gradient seed of a scalar loss (ones_like)
    targets: dict[tuple[int, float], torch.Tensor] = {}

    def target(logits: torch.Tensor, value: float) -> torch.Tensor:
        key = (len(logits), value)
        if key not in targets:
            targets[key] = torch.full_like(logits, value)
        return targets[key]

    def bce(logits: torch.Tensor, value: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(BCE-with-logits against ``value``, mean reduced; its gradient in the logits)."""
        t = target(logits, value)
        grad = torch.sigmoid(logits) - t
        grad.div_(logits.numel())
        return torch.binary_cross_entropy_with_logits(logits, t, None, None, 1), grad

    def run_epoch(order: torch.Tensor) -> tuple[np.ndarray, int]:
        losses = []
        with torch.no_grad():
            for index in batches(order, config, False):
                x = torch.index_select(data, 0, index)
                # (1) reconstruction step on encoder + decoder
                codes, encoder_saved = _dense_forward(encoder, x)
                out, decoder_saved = _dense_forward(decoder, codes)
                recon = torch._C._nn.mse_loss(out, x, 1)
                grad = aten.mse_loss_backward.default(one, out, x, 1)
                decoder_grads, grad = _dense_backward(decoder, decoder_saved, grad)
                encoder_grads, _ = _dense_backward(encoder, encoder_saved, grad, input_grad=False)
                opt_ae.step(encoder_grads + decoder_grads)
                # (2) discriminator step on prior samples (real) and the new codes (fake)
                codes, encoder_saved = _dense_forward(encoder, x)
                real = torch.randn(len(index), config.latent_dim, generator=generator)
                real_logits, real_saved = _dense_forward(critic, real)
                fake_logits, fake_saved = _dense_forward(critic, codes)
                real_loss, real_grad = bce(real_logits, 1.0)
                fake_loss, fake_grad = bce(fake_logits, 0.0)
                disc = real_loss + fake_loss
                fake_grads, _ = _dense_backward(critic, fake_saved, fake_grad, input_grad=False)
                real_grads, _ = _dense_backward(critic, real_saved, real_grad, input_grad=False)
                opt_disc.step([a + b for a, b in zip(fake_grads, real_grads, strict=True)])
                # (3) generator step on the encoder through the updated, frozen discriminator
                scores, scores_saved = _dense_forward(critic, codes)
                adv, grad = bce(scores, 1.0)
                _, grad = _dense_backward(critic, scores_saved, grad, weights=False)
                encoder_grads, _ = _dense_backward(encoder, encoder_saved, grad, input_grad=False)
                opt_ae.step(encoder_grads, blocks=1)
                losses.append(torch.stack((recon, adv, disc)))
            values = torch.stack(losses).tolist() if losses else []
        sums = np.zeros(3)
        for triple in values:
            sums += triple
        return sums, len(losses)

    return run_epoch
