"""STAS's causal transformer over time, run separately for every (episode, agent).

The layers are torch's ``nn.TransformerEncoderLayer`` (post-LN), so that their parameters,
their initialisation and a saved state's keys are torch's; :func:`run_temporal` runs them
either through torch's forward (``masks = "torch"``, and at inference) or, in training,
through :func:`encoder_forward`, the same computation written out so that every dropout, the
attention weights' included, draws its mask from random bits (:mod:`cast_rllib.decomposition.dropout`; decision
"stas-dropout-masks").
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from cast_rllib.decomposition.dropout import bit_dropout

DROPOUT_MASKS = ("bits", "torch")  # STASConfig.dropout_masks


def build_temporal(embed_dim: int, n_heads: int, n_layers: int, dropout: float, d_ff: int,
                   activation: str, layer_norm_eps: float) -> nn.TransformerEncoder:
    """The causal transformer over time. Dropout on the attention weights, the attention
    output and the feed-forward output (dropout1, dropout2); the STAS code has none inside its
    feed-forward block (``STAS/models/reward_model/mard/modules.py:178-186``), so torch's
    there (``layer.dropout``) is removed."""
    layer = nn.TransformerEncoderLayer(embed_dim, n_heads, dim_feedforward=d_ff,
                                       dropout=dropout, activation=activation,
                                       layer_norm_eps=layer_norm_eps, batch_first=True)
    layer.dropout = nn.Identity()
    return nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)


def _self_attention(attn: nn.MultiheadAttention, x: torch.Tensor, hidden: torch.Tensor,
                    training: bool) -> torch.Tensor:
    """Multi-head self-attention of ``x [S, T, E]`` with ``attn``'s parameters: scaled dot
    products, ``hidden [S, 1, T, T]`` (True = not attended) set to -inf, softmax, dropout of
    the weights, the weighted values, the output projection."""
    s, t, e = x.shape
    heads = attn.num_heads
    d = e // heads
    qkv = F.linear(x, attn.in_proj_weight, attn.in_proj_bias).view(s, t, 3, heads, d)
    q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each [S, H, T, d]
    scores = (q @ k.transpose(-1, -2)) / math.sqrt(d)
    weights = torch.softmax(scores.masked_fill(hidden, float("-inf")), dim=-1)
    context = bit_dropout(weights, attn.dropout, training) @ v  # [S, H, T, d]
    return attn.out_proj(context.transpose(1, 2).reshape(s, t, e))


def encoder_forward(encoder: nn.TransformerEncoder, x: torch.Tensor, causal: torch.Tensor,
                    padding: torch.Tensor) -> torch.Tensor:
    """``encoder(x, mask=causal, src_key_padding_mask=padding)`` for post-LN layers without an
    inner feed-forward dropout (:func:`build_temporal`), written out:
    ``x = norm1(x + dropout1(SA(x)))``, ``x = norm2(x + dropout2(linear2(act(linear1(x)))))``."""
    hidden = causal[None, None] | padding[:, None, None, :]
    for layer in encoder.layers:
        training = layer.training
        attended = _self_attention(layer.self_attn, x, hidden, training)
        x = layer.norm1(x + bit_dropout(attended, layer.dropout1.p, training))
        fed = layer.linear2(layer.activation(layer.linear1(x)))
        x = layer.norm2(x + bit_dropout(fed, layer.dropout2.p, training))
    return x


def run_temporal(encoder: nn.TransformerEncoder, h: torch.Tensor, m: torch.Tensor,
                 masks: str = "bits") -> torch.Tensor:
    """``h [B,T,N,E]`` through ``encoder`` separately for every (episode, agent), with a
    causal mask and a key-padding mask of the episode's real steps ``m [B,T]``; ``masks``:
    one of :data:`DROPOUT_MASKS`."""
    b, t, n, _ = h.shape
    seq = h.permute(0, 2, 1, 3).reshape(b * n, t, -1)
    causal = torch.triu(torch.ones(t, t, dtype=torch.bool, device=h.device),
                        diagonal=1)  # True = hidden
    padding = (m <= 0)[:, None, :].expand(b, n, t).reshape(b * n, t)
    if masks == "torch" or not encoder.training:  # inference: torch's forward, no dropout
        seq = encoder(seq, mask=causal, src_key_padding_mask=padding)
    else:
        seq = encoder_forward(encoder, seq, causal, padding)
    return seq.reshape(b, n, t, -1).permute(0, 2, 1, 3)  # [B, T, N, E]
