"""Gradient clipping under Lightning's mixed-precision plugins, with drivelab's fused optimisers.

Lightning's AMP plugin refuses ``gradient_clip_val`` beside any optimiser that unscales
gradients inside its step (the fused AdamW and Adam drivelab uses), for ``16-mixed`` and
``bf16-mixed`` alike. Only ``16-mixed`` has a loss scaler whose unscaling the clip must
follow; ``bf16-mixed`` has none, so its gradients are clipped as at full precision. Under
``16-mixed`` drivelab's optimisers are not fused (:func:`uses_loss_scaler`), and Lightning's
own path unscales, then clips.
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch.plugins.precision import MixedPrecision, Precision

# trainer.precision: Lightning's names that drivelab's paths are tested with (32-true the
# default; bf16-mixed autocasts on CPU and GPU; 16-mixed scales the loss, for GPUs)
PRECISIONS = ("32-true", "bf16-mixed", "16-mixed")


def uses_loss_scaler(trainer: Any) -> bool:
    """Whether ``trainer`` (or None, a module outside a Trainer) scales the loss (16-mixed)."""
    plugin = getattr(trainer, "precision_plugin", None)
    return isinstance(plugin, MixedPrecision) and plugin.scaler is not None


def clip_gradients(module: Any, optimizer: Any, clip_val: Any, algorithm: Any) -> None:
    """``module.clip_gradients`` (Lightning's default hook body), except that bf16-mixed clips
    with the plain precision plugin's clip: the same ``clip_grad_norm_`` / ``clip_grad_value_``
    over the optimiser's parameters, without the AMP plugin's refusal of fused optimisers."""
    plugin = module.trainer.precision_plugin
    if isinstance(plugin, MixedPrecision) and plugin.scaler is None and clip_val:
        algorithm = algorithm or module.trainer.gradient_clip_algorithm or "norm"
        Precision.clip_gradients(plugin, optimizer, float(clip_val), algorithm)
        return
    module.clip_gradients(optimizer, gradient_clip_val=clip_val, gradient_clip_algorithm=algorithm)
