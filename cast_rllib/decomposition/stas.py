"""STAS baseline: spatial-temporal return decomposition with Shapley attention (AAAI 2024).

STAS assumes the return is a *linear* sum of individual rewards over agents and steps:
``Q = sum_t sum_n r_hat_t^n``; the loss is ``E (Q - sum_t sum_n r_hat)^2`` over real steps
(the target is Q itself, not N * Q).

Architecture (``form = "code"``, :class:`STASNetwork`: the STAS code's,
``STAS/models/reward_model/mard/``):

1. each agent-step is embedded from (standardised observation, one-hot action) plus a learned
   time-position embedding;
2. a causal transformer runs over time separately for every (episode, agent), with a causal
   mask and a key-padding mask built per (episode, agent) from the episode's real steps;
3. a Shapley attention block mixes agents within a step: an agent embedding of a random order
   of the agents is added, and agent n attends (multi-head, its own query projection) only to
   its coalition (a set of the other agents, and itself); the projected outputs are averaged
   over ``n_coalitions`` sampled coalitions per training step. ``coalitions = "bernoulli"``
   (the STAS code, ``mard.py:19-24,39-44``): each agent's coalition holds every other agent
   with probability 0.5, independently (a uniform average over the subsets of the others);
   ``"permutation"``: the agents before n in a random ordering (the Shapley weighting of
   coalitions; ours before);
4. a linear head on the Shapley output gives ``r_hat[b, t, n]``.

``form = "skip"`` (:class:`STASSkipNetwork`) is this module's earlier network, which states
saved before ``form`` existed have: decision "stas-network" lists how it differs and what
that did to the ranking.

Dropout (``dropout``, the STAS code's ``emb_dropout`` 0.5, ``mard.py:51,71-72``) is where the
STAS code applies it, not on the input embedding: the attention weights, the attention output
and the feed-forward output of every temporal layer and of the Shapley block
(``STAS/models/reward_model/mard/modules.py:16-18,52-54,81,105-107,136,156,185``).
Its masks are drawn from random bits (``dropout_masks = "bits"``,
:mod:`cast_rllib.decomposition.dropout`; decision "stas-dropout-masks").

Inference is deterministic (eval mode: no dropout; the reference code samples coalitions and
agent orders there too): with ``N <= exact_shapley_max_agents`` the average is exact, over
*all* N! permutations or all ``2^(N-1)`` subsets of the others (the expectation over the
Bernoulli masks), otherwise over ``eval_coalitions`` coalitions drawn once from a fixed seed
(``eval_seed``) and reused on every call; likewise over the agent orders (``eval_orders``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from cast_rllib.configuration import ANY, check_keys, without_removed
from cast_rllib.decomposition.base import DecomposerBase, Inputs, cpu_state
from cast_rllib.decomposition.batch import TrajectoryBatch
from cast_rllib.decomposition.config import COMMON_REMOVED, budget_removed
from cast_rllib.decomposition.dropout import bit_dropout
from cast_rllib.decomposition.features import check_obs_vectors
from cast_rllib.decomposition.temporal import DROPOUT_MASKS, build_temporal, run_temporal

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
COALITIONS = ("bernoulli", "permutation")  # STASConfig.coalitions
FORMS = ("code", "skip")  # STASConfig.form: STASNetwork, STASSkipNetwork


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
    n_coalitions: int = 5  # coalitions per training step (STAS/configs/STAS_MPE.py:62)
    # Bernoulli(0.5) agent masks (STAS/models/reward_model/mard/mard.py:21-22) or "permutation"
    # (ours before; a state saved without this key loads with the default).
    coalitions: str = "bernoulli"
    dropout: float = 0.5  # STAS code's emb_dropout (mard.py:51,71-72); where: module docstring
    # ours: how the dropout masks are drawn in training, "bits" (one bit of a random 64-bit word
    # per entry: Bernoulli(0.5), faster updates, benchmarks/stas_update.py) or "torch" (torch's
    # dropout and encoder forward; a state saved without this key has it). Decision
    # "stas-dropout-masks".
    dropout_masks: str = "bits"
    # "code": the STAS code's network (STASNetwork); "skip": ours before (STASSkipNetwork),
    # the form of a state saved without this key. Decision "stas-network".
    form: str = "code"
    lr: float = 5e-4
    weight_decay: float = 1e-5
    max_len: int = 128  # ours: longest episode supported by the time embedding
    exact_shapley_max_agents: int = 5  # ours: the exact coalition average at inference to this N
    eval_coalitions: int = 32  # ours: fixed sampled coalitions at inference beyond it
    # ours: the agent orders of the code form's agent embedding that inference averages over:
    # all N! while N! <= eval_orders (N <= 3), else eval_orders drawn once from eval_seed
    eval_orders: int = 8
    eval_seed: int = 12345  # ours
    obs_vectors: tuple[tuple[int, int], ...] = ()  # ours: as CASTConfig.obs_vectors
    stats_episodes: int = 1024  # ours: sets the per-agent offsets; decision "align-agents"

    def __post_init__(self) -> None:
        for name in ("obs_dim", "n_actions", "n_agents", "embed_dim", "n_layers", "n_heads",
                     "n_coalitions", "max_len", "eval_coalitions", "eval_orders",
                     "stats_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"STASConfig.{name} must be a positive integer, got {value!r}")
        if self.embed_dim % self.n_heads:
            raise ValueError("STASConfig.embed_dim must be divisible by n_heads")
        if self.coalitions not in COALITIONS:
            raise ValueError(f"STASConfig.coalitions must be one of {COALITIONS}, "
                             f"got {self.coalitions!r}")
        if self.form not in FORMS:
            raise ValueError(f"STASConfig.form must be one of {FORMS}, got {self.form!r}")
        if self.dropout_masks not in DROPOUT_MASKS:
            raise ValueError(f"STASConfig.dropout_masks must be one of {DROPOUT_MASKS}, "
                             f"got {self.dropout_masks!r}")
        if isinstance(self.dropout, bool) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"STASConfig.dropout must be in [0, 1), got {self.dropout!r}")
        self.obs_vectors = check_obs_vectors(self.obs_vectors, self.obs_dim, "STASConfig")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "STASConfig":
        """Build from a plain dict; unknown or removed keys raise ``ValueError`` naming them."""
        check_keys(cls, without_removed(values, REMOVED, "STASConfig"), "STASConfig key")
        return cls(**values)

    @classmethod
    def from_saved(cls, values: dict[str, Any]) -> "STASConfig":
        """The config of a saved state, migrated as :meth:`CASTConfig.from_saved`; a state
        saved before ``form`` existed has the earlier network (``"skip"``), one saved before
        ``dropout_masks`` torch's masks (``"torch"``: a resumed fit continues its stream)."""
        values = {"form": "skip", "dropout_masks": "torch", **values}
        return cls.from_dict(without_removed(values, REMOVED, "STASConfig", saved=True))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def coalition_masks(perms: torch.Tensor) -> torch.Tensor:
    """``[..., K, N, N]`` bool from orderings ``[..., K, N]``: ``mask[k, n, m]`` = agent m is in
    agent n's coalition under permutation k (m precedes n, or m == n)."""
    position = torch.argsort(perms, dim=-1)  # position[..., k, agent]
    return position[..., None, :] <= position[..., :, None]


def agent_orders(n_agents: int, count: int | None = None,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """``[P, N]`` orderings of the agents: all ``N!`` (``count=None``), else ``count`` drawn
    from ``generator``."""
    if count is None:
        return torch.tensor(list(itertools.permutations(range(n_agents))), dtype=torch.long)
    return torch.stack([torch.randperm(n_agents, generator=generator) for _ in range(count)])


def bernoulli_masks(n_agents: int, samples: int,
                    generator: torch.Generator | None = None) -> torch.Tensor:
    """``[K, N, N]`` bool: every agent's coalition holds each other agent with probability 0.5,
    independently, and itself (``STAS/models/reward_model/mard/mard.py:19-24``: ``bernoulli(0.5)``
    on an ``[N, N]`` attention mask, the diagonal set to 1; one mask per sample, shared by the
    batch)."""
    draw = torch.rand(samples, n_agents, n_agents, generator=generator) < 0.5
    return draw | torch.eye(n_agents, dtype=torch.bool)


def all_subset_masks(n_agents: int) -> torch.Tensor:
    """``[2^(N-1), N, N]`` bool: row n of mask k holds agent n and the other agents picked by
    the bits of k. Agent n's Shapley-block output reads row n only, so the average over these
    masks is exactly the expectation over :func:`bernoulli_masks` (every subset of the others
    with weight ``2^-(N-1)``)."""
    k = 2 ** (n_agents - 1)
    bits = ((torch.arange(k)[:, None] >> torch.arange(n_agents - 1)) & 1).bool()  # [K, N-1]
    masks = torch.zeros(k, n_agents, n_agents, dtype=torch.bool)
    for n in range(n_agents):
        masks[:, n, [m for m in range(n_agents) if m != n]] = bits
        masks[:, n, n] = True
    return masks


def _temporal(cfg: STASConfig, d_ff: int, activation: str,
              layer_norm_eps: float) -> nn.TransformerEncoder:
    """:func:`build_temporal` at ``cfg``'s sizes and dropout."""
    return build_temporal(cfg.embed_dim, cfg.n_heads, cfg.n_layers, cfg.dropout, d_ff,
                          activation, layer_norm_eps)


def _drop(module: nn.Dropout, x: torch.Tensor, masks: str) -> torch.Tensor:
    """``module(x)``, its masks drawn as ``masks`` (``STASConfig.dropout_masks``) says."""
    return bit_dropout(x, module.p, module.training) if masks == "bits" else module(x)


class STASNetwork(nn.Module):
    """The STAS code's network (``form = "code"``, ``STAS/models/reward_model/mard/``):

    * ``state_emb(o) + action_emb(a) + pos_embedding(t)`` (mard.py:64-69,83-84; one linear
      on [o, one-hot a] here), no agent embedding before the temporal layers;
    * ``n_layers`` causal post-LN transformer layers over time per agent, feed-forward width
      ``embed_dim`` with GELU, LayerNorm eps 1e-12 (mard.py:71, modules.py:7-33,165-186;
      torch's layer adds the input, not the attention output, before the second norm);
    * the Shapley block (mard.py:8-47, modules.py:86-137): an agent embedding of a random
      order of the agents is added (one order per forward pass, mard.py:33-36); multi-head
      attention among the agents with one query projection per agent (modules.py:102,117)
      and shared keys and values, restricted to each coalition mask, its output projected
      and dropped out (modules.py:135-136), and averaged over the coalitions;
    * a linear head on the Shapley output (mard.py:73,91) gives ``r_hat[b, t, n]``.
    """

    def __init__(self, cfg: STASConfig, feat_dim: int) -> None:
        super().__init__()
        e, n = cfg.embed_dim, cfg.n_agents
        self.n_heads = cfg.n_heads
        self.inp = nn.Linear(feat_dim + cfg.n_actions, e)
        self.time = nn.Embedding(cfg.max_len, e)
        self.agent = nn.Embedding(n, e)
        self.temporal = _temporal(cfg, d_ff=e, activation="gelu", layer_norm_eps=1e-12)
        self.dropout_masks = cfg.dropout_masks
        self.q_weight = nn.Parameter(torch.stack([nn.Linear(e, e).weight.detach()
                                                  for _ in range(n)]))  # [N, E_out, E_in]
        self.q_bias = nn.Parameter(torch.zeros(n, e))
        self.k, self.v, self.out = nn.Linear(e, e), nn.Linear(e, e), nn.Linear(e, e)
        self.attn_dropout, self.out_dropout = nn.Dropout(cfg.dropout), nn.Dropout(cfg.dropout)
        self.head = nn.Linear(e, 1)

    def shapley(self, h: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
        """``h [B,T,N,E]`` (agent embedding added), coalition masks ``[K,N,N]`` -> the
        coalition-averaged Shapley output ``[B,T,N,E]``."""
        b, t, n, e = h.shape
        heads, d = self.n_heads, e // self.n_heads
        q = (torch.einsum("btne,nfe->btnf", h, self.q_weight) + self.q_bias).view(b, t, n,
                                                                                  heads, d)
        k, v = self.k(h).view(b, t, n, heads, d), self.v(h).view(b, t, n, heads, d)
        scores = torch.einsum("btnhd,btmhd->bthnm", q, k) / math.sqrt(d)
        scores = scores[:, :, None].masked_fill(~masks[None, None, :, None], float("-inf"))
        weights = torch.softmax(scores, dim=-1)  # [B, T, K, H, N, N]
        if self.training and self.out_dropout.p > 0:  # each coalition's output dropped apart
            per = torch.einsum("btkhnm,btmhd->btknhd",
                               _drop(self.attn_dropout, weights, self.dropout_masks), v)
            return _drop(self.out_dropout, self.out(per.reshape(b, t, -1, n, e)),
                         self.dropout_masks).mean(dim=2)
        ctx = torch.einsum("btkhnm,btmhd->btnhd", weights, v) / masks.shape[0]
        return self.out(ctx.reshape(b, t, n, e))  # the same average, linear in the context

    def forward(self, x: torch.Tensor, a: torch.Tensor, m: torch.Tensor, masks: torch.Tensor,
                orders: torch.Tensor) -> torch.Tensor:
        """``x [B,T,N,F]``, ``a [B,T,N,A]``, ``m [B,T]``, coalition masks ``[K,N,N]``, agent
        orders ``[P,N]`` of the agent embedding (the output is averaged over them) ->
        ``r_hat [B,T,N]``."""
        t = x.shape[1]
        h = self.inp(torch.cat([x, a], dim=-1)) + self.time.weight[:t][None, :, None, :]
        h = run_temporal(self.temporal, h, m, self.dropout_masks)
        out = [self.head(self.shapley(h + self.agent.weight[order][None, None], masks))
               for order in orders]
        return torch.stack(out).mean(dim=0).squeeze(-1)


class STASSkipNetwork(nn.Module):
    """The earlier form (``form = "skip"``, ours), kept so that its saved states load: a fixed
    agent embedding added before the temporal layers (feed-forward width ``2 * embed_dim``,
    ReLU), a single-head Shapley block with shared projections and no output projection, and
    the head on ``[shapley output, temporal output, step embedding]``."""

    def __init__(self, cfg: STASConfig, feat_dim: int) -> None:
        super().__init__()
        e = cfg.embed_dim
        self.inp = nn.Linear(feat_dim + cfg.n_actions, e)
        self.time = nn.Embedding(cfg.max_len, e)
        self.agent = nn.Embedding(cfg.n_agents, e)
        self.temporal = _temporal(cfg, d_ff=2 * e, activation="relu", layer_norm_eps=1e-5)
        self.dropout_masks = cfg.dropout_masks
        self.q, self.k, self.v = nn.Linear(e, e), nn.Linear(e, e), nn.Linear(e, e)
        self.attn_dropout, self.out_dropout = nn.Dropout(cfg.dropout), nn.Dropout(cfg.dropout)
        self.head = nn.Linear(3 * e, 1)

    def forward(self, x: torch.Tensor, a: torch.Tensor, m: torch.Tensor, masks: torch.Tensor,
                orders: torch.Tensor | None = None) -> torch.Tensor:
        """As :meth:`STASNetwork.forward`; ``orders`` is not read (no agent-order embedding)."""
        t = x.shape[1]
        h0 = self.inp(torch.cat([x, a], dim=-1))
        h = run_temporal(self.temporal, h0 + self.time.weight[:t][None, :, None, :]
                         + self.agent.weight[None, None, :, :], m, self.dropout_masks)
        q, k, v = self.q(h), self.k(h), self.v(h)
        scores = torch.einsum("btne,btme->btnm", q, k) / math.sqrt(h.shape[-1])
        scores = scores[:, :, None].masked_fill(~masks[None, None], float("-inf"))  # [B,T,K,N,N]
        weights = torch.softmax(scores, dim=-1)
        if self.training and self.out_dropout.p > 0:  # each coalition's output dropped apart
            per = torch.einsum("btknm,btme->btkne",
                               _drop(self.attn_dropout, weights, self.dropout_masks), v)
            z = _drop(self.out_dropout, per, self.dropout_masks).mean(dim=2)
        else:  # the same average without the [B, T, K, N, E] intermediate
            z = torch.einsum("btknm,btme->btne", weights, v) / masks.shape[0]
        return self.head(torch.cat([z, h, h0], dim=-1)).squeeze(-1)


NETWORKS = {"code": STASNetwork, "skip": STASSkipNetwork}


class STASModel(DecomposerBase):
    """The STAS reward decomposer (``method = "stas"``) under the ``RewardDecomposer`` protocol."""

    method = "stas"

    def __init__(self, config: STASConfig) -> None:
        super().__init__(config)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            # fit() trains, then evaluates again
            self.net = NETWORKS[config.form](config, self.features.n_features).eval()
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.lr,
                                    weight_decay=config.weight_decay)
        self.updates = 0
        self.agent_shift = np.zeros(config.n_agents)
        self._eval_masks = self._inference_masks()
        self._eval_orders = self._inference_orders()

    def _inference_masks(self) -> torch.Tensor:
        """The fixed coalitions of inference: exact up to ``exact_shapley_max_agents``, else
        ``eval_coalitions`` drawn from ``eval_seed``."""
        c, n = self.config, self.config.n_agents
        exact = n <= c.exact_shapley_max_agents
        if c.coalitions == "bernoulli":
            return all_subset_masks(n) if exact else bernoulli_masks(
                n, c.eval_coalitions, torch.Generator().manual_seed(c.eval_seed))
        return coalition_masks(agent_orders(n) if exact else agent_orders(
            n, c.eval_coalitions, torch.Generator().manual_seed(c.eval_seed)))

    def _inference_orders(self) -> torch.Tensor:
        """``[P, N]``: the agent orders inference averages the code form's output over (all
        N! up to ``eval_orders``, else ``eval_orders`` drawn from ``eval_seed``); one, the
        identity, for the skip form, which reads none."""
        c, n = self.config, self.config.n_agents
        if c.form == "skip":
            return torch.arange(n)[None]
        if math.factorial(n) <= c.eval_orders:
            return agent_orders(n)
        return agent_orders(n, c.eval_orders, torch.Generator().manual_seed(c.eval_seed + 1))

    def _training_orders(self) -> torch.Tensor:
        """``[1, N]``: a fresh random agent order for one training step (the STAS code
        shuffles the agent embedding at every forward pass, mard.py:33-36)."""
        n = self.config.n_agents
        if self.config.form == "skip":
            return torch.arange(n)[None]
        return agent_orders(n, 1, self.torch_gen)

    @contextlib.contextmanager
    def _seeded_dropout(self) -> Iterator[None]:
        """Dropout draws from torch's global RNG: for a fit it is forked and seeded from the
        model's own generator, so that a fit is reproducible from the model's state (seed or
        ``state_dict``) and the caller's RNG is left as it was. Without dropout nothing is
        drawn (the generator's stream is the one of a model without dropout)."""
        if self.config.dropout == 0:
            yield
            return
        seed = int(torch.randint(0, 2 ** 62, (1,), generator=self.torch_gen))
        cuda = self.device.type == "cuda"
        devices = [self.device.index if self.device.index is not None
                   else torch.cuda.current_device()] if cuda else []
        with torch.random.fork_rng(devices=devices):
            torch.manual_seed(seed)
            yield

    def _training_masks(self) -> torch.Tensor:
        """``n_coalitions`` fresh coalitions ``[K, N, N]`` for one training step."""
        c = self.config
        if c.coalitions == "bernoulli":
            return bernoulli_masks(c.n_agents, c.n_coalitions, self.torch_gen)
        return coalition_masks(agent_orders(c.n_agents, c.n_coalitions, self.torch_gen))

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
        with self._seeded_dropout():
            for inp in self._minibatches(batch, idx, steps, batch_size):
                masks = self._training_masks().to(self.device)
                orders = self._training_orders().to(self.device)
                pred = (self.net(inp.x, inp.a, inp.m, masks, orders)
                        * inp.m[..., None]).sum(dim=(1, 2))
                loss_t = ((inp.q - pred) ** 2).mean()
                self.opt.zero_grad(set_to_none=True)
                loss_t.backward()
                self.opt.step()
                self.updates += 1
                loss = float(loss_t.detach())
        self.net.eval()  # per-agent offsets summing to 0 (decision "align-agents")
        sample = np.sort(self.rng.permutation(batch.n_episodes)[: self.config.stats_episodes])
        masks, orders = self._eval_masks.to(self.device), self._eval_orders.to(self.device)
        raw = self._map(batch.select(sample),
                        lambda inp: self.net(inp.x, inp.a, inp.m, masks, orders), chunk=128)
        means = raw[batch.mask[sample]].mean(axis=0)
        self.agent_shift = means.mean() - means
        return {"loss_trans": loss}

    def individual_rewards(self, batch: TrajectoryBatch) -> np.ndarray:
        """``r_hat [B, T, N]`` in units of Q (deterministic Shapley average)."""
        self._check(batch)
        self.net.eval()  # no dropout at inference
        scale, base = self._q_scale(), self._step_baseline()
        shift = torch.as_tensor(self.agent_shift, dtype=torch.float32, device=self.device)
        masks, orders = self._eval_masks.to(self.device), self._eval_orders.to(self.device)
        return self._map(batch, lambda inp: (self.net(inp.x, inp.a, inp.m, masks, orders)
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
        saved = self._load_base_state(state, ("obs_dim", "n_actions", "n_agents", "embed_dim",
                                               "n_layers", "n_heads", "max_len", "obs_vectors",
                                               "form"))
        self.net.load_state_dict(state["net"])
        # a resumed fit draws its masks as the saved one did (decision "stas-dropout-masks")
        masks = saved.dropout_masks
        self.config = dataclasses.replace(self.config, dropout_masks=masks)
        self.net.dropout_masks = masks
        self.opt.load_state_dict(state["opt"])
        self.updates = state["updates"]
        self.agent_shift = np.array(state["agent_shift"])
