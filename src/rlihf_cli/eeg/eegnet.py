"""EEGNet (Lawhern et al., 2018, J. Neural Eng. 15:056013), written in torch.

A compact CNN for EEG: a temporal convolution learns band-pass filters, a depthwise
convolution over all electrodes learns one spatial filter set per temporal filter, and a
separable convolution mixes them in time. Max-norm constraints (1 on the spatial filters,
0.25 on the classifier) regularise it as in the paper. Input is ``[batch, channels, times]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class EEGNetShape:
    """The architecture's hyperparameters (the paper's EEGNet-8,2 by default)."""

    n_channels: int
    n_times: int
    n_classes: int = 2
    F1: int = 8  # temporal filters
    D: int = 2  # spatial filters per temporal filter
    F2: int = 16  # pointwise filters of the separable convolution
    kernel_length: int = 128  # temporal kernel, samples (half the sampling rate)
    separable_length: int = 16  # temporal kernel of the separable convolution, samples
    dropout: float = 0.25  # 0.25 for cross-subject, 0.5 within-subject (paper)
    spatial_max_norm: float = 1.0
    dense_max_norm: float = 0.25


def _same_in_time(kernel: int) -> nn.ZeroPad2d:
    """Zero padding that keeps the length through a temporal kernel (Keras 'same', also for even kernels)."""
    return nn.ZeroPad2d(((kernel - 1) // 2, kernel // 2, 0, 0))


class EEGNet(nn.Module):
    def __init__(self, shape: EEGNetShape):
        super().__init__()
        if shape.n_times < 32:
            raise ValueError(f"EEGNet needs at least 32 time samples (two pooling stages of 4 and 8), got {shape.n_times}")
        self.shape = shape
        f1d = shape.F1 * shape.D
        self.temporal = nn.Sequential(_same_in_time(shape.kernel_length), nn.Conv2d(1, shape.F1, (1, shape.kernel_length), bias=False))
        self.bn1 = nn.BatchNorm2d(shape.F1)
        self.spatial = nn.Conv2d(shape.F1, f1d, (shape.n_channels, 1), groups=shape.F1, bias=False)
        self.bn2 = nn.BatchNorm2d(f1d)
        self.pool1 = nn.AvgPool2d((1, 4))
        self.drop1 = nn.Dropout(shape.dropout)
        self.separable_depth = nn.Sequential(
            _same_in_time(shape.separable_length), nn.Conv2d(f1d, f1d, (1, shape.separable_length), groups=f1d, bias=False)
        )
        self.separable_point = nn.Conv2d(f1d, shape.F2, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(shape.F2)
        self.pool2 = nn.AvgPool2d((1, 8))
        self.drop2 = nn.Dropout(shape.dropout)
        self.classifier = nn.Linear(shape.F2 * (shape.n_times // 4 // 8), shape.n_classes)
        self.elu = nn.ELU()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        x = self.bn1(self.temporal(x.unsqueeze(1)))  # [B, F1, C, T]
        x = self.drop1(self.pool1(self.elu(self.bn2(self.spatial(x)))))  # [B, F1*D, 1, T/4]
        x = self.separable_point(self.separable_depth(x))
        x = self.drop2(self.pool2(self.elu(self.bn3(x))))  # [B, F2, 1, T/32]
        return x.flatten(1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Class logits for ``x`` of shape ``[batch, channels, times]``."""
        return self.classifier(self.features(x))

    @torch.inference_mode()
    def eval_logits(self, x: torch.Tensor) -> torch.Tensor:
        """The same logits in eval mode, with the first block evaluated spatial filters first.

        Temporal convolution, the first batch norm (affine in eval mode) and the depthwise
        spatial convolution are all linear, so each spatial filter ``k`` (of temporal filter
        ``f = k // D``) gives ``a_f * ((sum_c W[k, c] x_c) * h_f) + b_f * sum_c W[k, c]``:
        16 temporal convolutions of one mixed signal each instead of 8 over every channel,
        about 15x fewer operations for 32 channels. Equal to ``forward`` up to float rounding.
        """
        if self.training:
            raise RuntimeError("eval_logits needs the network in eval mode")
        shape = self.shape
        weights = self.spatial.weight[:, 0, :, 0]  # [F1*D, C]
        bn = self.bn1
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)  # a_f
        shift = bn.bias - bn.running_mean * scale  # b_f
        owner = torch.arange(shape.F1 * shape.D) // shape.D  # temporal filter of each spatial filter
        mixed = torch.einsum("kc,bct->bkt", weights, x)  # [B, F1*D, T]
        kernels = self.temporal[1].weight[:, 0, 0, :][owner].unsqueeze(1)  # [F1*D, 1, L]
        padded = nn.functional.pad(mixed, ((shape.kernel_length - 1) // 2, shape.kernel_length // 2))
        y = nn.functional.conv1d(padded, kernels, groups=shape.F1 * shape.D)
        y = y * scale[owner][None, :, None] + (shift[owner] * weights.sum(dim=1))[None, :, None]
        x = self.pool1(self.elu(self.bn2(y.unsqueeze(2))))  # dropout is the identity in eval mode
        x = self.separable_point(self.separable_depth(x))
        return self.classifier(self.pool2(self.elu(self.bn3(x))).flatten(1))

    @torch.no_grad()
    def apply_max_norm(self) -> None:
        """Clip each spatial filter and each classifier unit to its max norm (call after every step)."""
        self.spatial.weight.copy_(torch.renorm(self.spatial.weight, p=2, dim=0, maxnorm=self.shape.spatial_max_norm))
        self.classifier.weight.copy_(torch.renorm(self.classifier.weight, p=2, dim=0, maxnorm=self.shape.dense_max_norm))
