"""STAS baseline: spatial-temporal return decomposition with Shapley attention (AAAI 2024).

STAS assumes the return is a *linear* sum of individual rewards over agents and steps:
``Q = sum_t sum_n r_hat_t^n``; the loss is ``E (Q - sum_t sum_n r_hat)^2`` over real steps
(the target is Q itself, not N * Q).

Architecture (per :class:`STASConfig`):

1. each agent-step is embedded from (standardised observation, one-hot action) plus a learned
   time-position and agent embedding;
2. a causal transformer runs over time separately for every (episode, agent), with a causal
   mask and a key-padding mask built per (episode, agent) from the episode's real steps;
3. a Shapley attention block mixes agents within a step: for a permutation of the agents,
   agent n attends (single- or multi-head) only to its coalition (the agents before it, and
   itself); outputs are averaged over permutations -- a Monte-Carlo estimate of the
   permutation (Shapley) average with ``n_coalitions`` random permutations in training;
4. a linear head on ``[shapley output, temporal output, step embedding]`` (a skip connection
   that keeps the step's own input in reach) gives ``r_hat[b, t, n]``.

Inference is deterministic (the reference code samples coalitions there too): the average is
taken over *all* N! permutations when ``N <= exact_shapley_max_agents`` (the exact Shapley
weighting of coalitions), otherwise over ``eval_coalitions`` permutations drawn once from a
fixed seed (``eval_seed``) and reused on every call.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from cast_rllib.configuration import ANY, check_keys, without_removed
from cast_rllib.decomposition.base import DecomposerBase, Inputs, cpu_state
from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.config import COMMON_REMOVED, budget_removed
from cast_rllib.decomposition.features import check_obs_vectors

# The default fit budget (the STAS code's settings), for offline use; under RLlib the
# connector passes its own (decision "fit-budget"): its trans_steps are STAS's updates.
STEPS = 50  # updates per fit
BATCH_SIZE = 256  # episodes per minibatch
# Fields of earlier versions, as CASTConfig's REMOVED (a saved state with them loads).
REMOVED: dict[str, tuple[Any, str]] = {
    **COMMON_REMOVED,
    **budget_removed("STASModel", {"batch_size": "batch_size", "steps": "trans_steps"}),
    "val_fraction": (ANY, "it was never read: STAS keeps the last state"),
    "val_max_episodes": (ANY, "it was never read"),
}


@dataclass
class STASConfig:
    """STAS sizes and optimisation (defaults: the STAS code's settings; others marked ours).
    The fit budget is an argument of :meth:`STASModel.fit`."""

    obs_dim: int
    n_actions: int
    n_agents: int
    seed: int = 0
    embed_dim: int = 128
    n_layers: int = 3
    n_heads: int = 4
    n_coalitions: int = 5  # Monte-Carlo permutations per training step
    lr: float = 5e-4
    weight_decay: float = 1e-5
    max_len: int = 128  # ours: longest episode supported by the time embedding
    exact_shapley_max_agents: int = 5  # ours: N! permutations at inference up to this N
    eval_coalitions: int = 32  # ours: fixed permutations at inference beyond it
    eval_seed: int = 12345  # ours
    obs_vectors: tuple[tuple[int, int], ...] = ()  # ours: as CASTConfig.obs_vectors
    stats_episodes: int = 1024  # ours: sets the per-agent offsets; decision "align-agents"

    def __post_init__(self) -> None:
        for name in ("obs_dim", "n_actions", "n_agents", "embed_dim", "n_layers", "n_heads",
                     "n_coalitions", "max_len", "eval_coalitions", "stats_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"STASConfig.{name} must be a positive integer, got {value!r}")
        if self.embed_dim % self.n_heads:
            raise ValueError("STASConfig.embed_dim must be divisible by n_heads")
        self.obs_vectors = check_obs_vectors(self.obs_vectors, self.obs_dim, "STASConfig")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "STASConfig":
        """Build from a plain dict; unknown or removed keys raise ``ValueError`` naming them."""
        check_keys(cls, without_removed(values, REMOVED, "STASConfig"), "STASConfig key")
        return cls(**values)

    @classmethod
    def from_saved(cls, values: dict[str, Any]) -> "STASConfig":
        """The config of a saved state, migrated as :meth:`CASTConfig.from_saved`."""
        return cls.from_dict(without_removed(values, REMOVED, "STASConfig", saved=True))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def coalition_masks(perms: torch.Tensor) -> torch.Tensor:
    """``[K, N, N]`` bool: ``mask[k, n, m]`` = agent m is in agent n's coalition under
    permutation k (m precedes n, or m == n)."""
    position = torch.argsort(perms, dim=1)  # position[k, agent]
    return position[:, None, :] <= position[:, :, None]


class STASNetwork(nn.Module):
    def __init__(self, cfg: STASConfig, feat_dim: int) -> None:
        super().__init__()
        e = cfg.embed_dim
        self.inp = nn.Linear(feat_dim + cfg.n_actions, e)
        self.time = nn.Embedding(cfg.max_len, e)
        self.agent = nn.Embedding(cfg.n_agents, e)
        layer = nn.TransformerEncoderLayer(e, cfg.n_heads, dim_feedforward=2 * e, dropout=0.0,
                                           batch_first=True)
        self.temporal = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.q, self.k, self.v = nn.Linear(e, e), nn.Linear(e, e), nn.Linear(e, e)
        self.head = nn.Linear(3 * e, 1)

    def forward(self, x: torch.Tensor, a: torch.Tensor, m: torch.Tensor,
                masks: torch.Tensor) -> torch.Tensor:
        """``x [B,T,N,F]``, ``a [B,T,N,A]``, ``m [B,T]``, coalition masks ``[K,N,N]`` ->
        ``r_hat [B,T,N]``."""
        b, t, n, _ = x.shape
        h0 = self.inp(torch.cat([x, a], dim=-1))
        h = h0 + self.time.weight[:t][None, :, None, :] + self.agent.weight[None, None, :, :]
        seq = h.permute(0, 2, 1, 3).reshape(b * n, t, -1)
        causal = torch.triu(torch.ones(t, t, dtype=torch.bool, device=x.device),
                            diagonal=1)  # True = hidden
        padding = (m <= 0)[:, None, :].expand(b, n, t).reshape(b * n, t)
        seq = self.temporal(seq, mask=causal, src_key_padding_mask=padding)
        h = seq.reshape(b, n, t, -1).permute(0, 2, 1, 3)  # [B, T, N, E]
        q, k, v = self.q(h), self.k(h), self.v(h)
        scores = torch.einsum("btne,btme->btnm", q, k) / math.sqrt(h.shape[-1])
        scores = scores[:, :, None].masked_fill(~masks[None, None], float("-inf"))  # [B,T,K,N,N]
        z = torch.einsum("btknm,btme->btne", torch.softmax(scores, dim=-1), v) / masks.shape[0]
        return self.head(torch.cat([z, h, h0], dim=-1)).squeeze(-1)


class STASModel(DecomposerBase):
    """The STAS reward decomposer (``method = "stas"``) under the ``RewardDecomposer`` protocol."""

    method = "stas"

    def __init__(self, config: STASConfig) -> None:
        super().__init__(config)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            # fit() trains, then evaluates again
            self.net = STASNetwork(config, self.features.n_features).eval()
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.lr,
                                    weight_decay=config.weight_decay)
        self.updates = 0
        self.agent_shift = np.zeros(config.n_agents)
        self._eval_masks = self._inference_masks()

    def _inference_masks(self) -> torch.Tensor:
        n = self.config.n_agents
        if n <= self.config.exact_shapley_max_agents:
            perms = torch.tensor(list(itertools.permutations(range(n))), dtype=torch.long)
        else:
            gen = torch.Generator().manual_seed(self.config.eval_seed)
            perms = torch.stack([torch.randperm(n, generator=gen)
                                 for _ in range(self.config.eval_coalitions)])
        return coalition_masks(perms)

    def fit(self, batch: TrajectoryBatch, *, trans_steps: int = STEPS, inv_steps: int = 0,
            batch_size: int = BATCH_SIZE) -> dict[str, float]:
        """``trans_steps`` Adam updates on minibatches of ``batch_size`` episodes (the
        regression of Q, as CAST's Phi_trans); STAS has no inverse model, so ``inv_steps``
        must be 0 (the connector passes 0 to a model whose ``trains_inv`` is False)."""
        self._check(batch)
        if batch.horizon > self.config.max_len:
            raise ValueError(f"obs: episodes of {batch.horizon} steps exceed STASConfig.max_len="
                             f"{self.config.max_len}")
        steps, _, batch_size = self._fit_budget(trans_steps, inv_steps, batch_size)
        self._update_statistics(batch)
        idx = np.arange(batch.n_episodes)
        self.net.train()
        loss = float("nan")
        for inp in self._minibatches(batch, idx, steps, batch_size):
            perms = torch.stack([torch.randperm(self.config.n_agents, generator=self.torch_gen)
                                 for _ in range(self.config.n_coalitions)])
            pred = (self.net(inp.x, inp.a, inp.m, coalition_masks(perms).to(self.device))
                    * inp.m[..., None]).sum(dim=(1, 2))
            loss_t = ((inp.q - pred) ** 2).mean()
            self.opt.zero_grad(set_to_none=True)
            loss_t.backward()
            self.opt.step()
            self.updates += 1
            loss = float(loss_t.detach())
        self.net.eval()  # per-agent offsets summing to 0 (decision "align-agents")
        sample = np.sort(self.rng.permutation(batch.n_episodes)[: self.config.stats_episodes])
        masks = self._eval_masks.to(self.device)
        raw = self._map(batch.select(sample),
                        lambda inp: self.net(inp.x, inp.a, inp.m, masks), chunk=128)
        means = raw[batch.mask[sample]].mean(axis=0)
        self.agent_shift = means.mean() - means
        return {"loss_trans": loss}

    def individual_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """``r_hat [B, T, N]`` in units of Q (deterministic Shapley average)."""
        self._check(batch)
        scale, base = self._q_scale(), self._step_baseline()
        shift = torch.as_tensor(self.agent_shift, dtype=torch.float32, device=self.device)
        masks = self._eval_masks.to(self.device)
        return self._map(batch, lambda inp: (self.net(inp.x, inp.a, inp.m, masks)
                                             + shift) * scale + base, chunk=128)

    def redistribute(self, batch: TrajectoryBatch) -> np.ndarray:
        return self.individual_rewards(batch)

    def state_dict(self) -> dict[str, Any]:
        return {**self._base_state(), "net": cpu_state(self.net.state_dict()),
                "opt": cpu_state(self.opt.state_dict()), "updates": self.updates,
                "agent_shift": self.agent_shift.copy()}

    def _networks(self) -> list[torch.nn.Module]:
        return [self.net]

    def _optimizers(self) -> list[torch.optim.Optimizer]:
        return [self.opt]

    def _load_state(self, state: dict[str, Any]) -> None:
        self._load_base_state(state, ("obs_dim", "n_actions", "n_agents", "embed_dim",
                                      "n_layers", "n_heads", "max_len", "obs_vectors"))
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.updates = state["updates"]
        self.agent_shift = np.array(state["agent_shift"])
