"""Dropout whose Bernoulli(0.5) masks come from random bits (decision "stas-dropout-masks").

Torch's CPU dropout draws one uniform number per element (``bernoulli_``), which took ~23 %
of a STAS update at the STAS code's rate 0.5. At rate 0.5 a keep-mask is a fair coin per
element, so 64 of them are one random 64-bit word: :func:`bit_dropout` draws a word per 64
elements and expands each byte to its eight scaled mask values through a 256-row table. The
masks are Bernoulli(0.5) (to torch's ``randint`` bias over 2^64 - 1 values, ~1e-19) and
independent (the words come from the same global RNG as torch's dropout, so a seeded fit
stays reproducible); only the stream differs from ``bernoulli_``'s. Other rates fall back to
torch's dropout.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

BIT_RATE = 0.5  # the one rate whose masks are random bits
_TABLES: dict[torch.device, torch.Tensor] = {}  # per device: [256, 8] byte -> 8 mask values


def _table(device: torch.device) -> torch.Tensor:
    """``[256, 8]`` float: row b holds ``2 * bit_i(b)`` (kept values scaled by 1 / (1 - 0.5))."""
    if device not in _TABLES:
        codes = torch.arange(256)
        bits = (codes[:, None] >> torch.arange(8)) & 1
        _TABLES[device] = (bits.float() / (1.0 - BIT_RATE)).to(device)
    return _TABLES[device]


def bit_mask(shape: torch.Size, device: torch.device) -> torch.Tensor:
    """A float ``[shape]`` mask of ``0`` and ``2``, each entry kept with probability 1/2."""
    n = shape.numel()
    words = torch.randint(-2 ** 63, 2 ** 63 - 1, (-(-n // 64),), dtype=torch.int64,
                          device=device)
    values = _table(device).index_select(0, words.view(torch.uint8).int())  # [8 * words, 8]
    return values.view(-1)[:n].view(shape)


def bit_dropout(x: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """``F.dropout(x, p, training)`` in distribution; at ``p = 0.5`` the mask is random bits."""
    if not training or p == 0:
        return x
    if p != BIT_RATE:
        return F.dropout(x, p, training=True)
    return x * bit_mask(x.shape, x.device)


