"""ViLT-style policy (after ATM / LIBERO): image patch tokens, a language token and joint-state
tokens go through one transformer; each joint's output token predicts that joint's T future
positions as deltas from q_t. Loss: the paper's masked MSE (invisible target joints add nothing).
"""

from __future__ import annotations

import torch
from torch import nn

from schemas.joints import NUM_JOINTS
from training.config import TrainConfig
from training.data import NUM_STATE_JOINTS


class PatchEncoder(nn.Module):
    """Small conv patch encoder: a stride-4 conv stem, then a strided conv that cuts patch tokens."""

    def __init__(self, image_size: int, patch_size: int, d_model: int):
        super().__init__()
        stem = 24
        first = 4 if patch_size % 4 == 0 else 2 if patch_size % 2 == 0 else 1
        self.stem = nn.Sequential(nn.Conv2d(3, stem, first, stride=first), nn.GELU())
        inner = patch_size // first
        self.patchify = nn.Conv2d(stem, d_model, inner, stride=inner)
        self.num_tokens = (image_size // patch_size) ** 2
        self.pos = nn.Parameter(torch.zeros(1, self.num_tokens, d_model))
        nn.init.normal_(self.pos, std=0.02)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        x = image.float() / 255.0 - 0.5  # (B, 3, S, S) uint8 -> centred floats
        x = self.patchify(self.stem(x))  # (B, D, S/p, S/p)
        return x.flatten(2).transpose(1, 2) + self.pos


class ViLTPolicy(nn.Module):
    """Tokens: [image patches] [language] [joint state]; state tokens are one per joint (42) or one
    per hand (2), `cfg.state_tokens`. Each state token's output predicts its joints' T future steps."""

    # Buffers (register_buffer in __init__): (1, 1, 42, 3), a scalar, (1, T, 42, 1).
    state_mean: torch.Tensor
    state_std: torch.Tensor
    delta_scale: torch.Tensor

    def __init__(
        self,
        cfg: TrainConfig,
        text_dim: int,
        state_mean: torch.Tensor,
        state_std: float,
        delta_scale: torch.Tensor | None = None,
    ):
        super().__init__()
        d = cfg.d_model
        self.horizon = cfg.horizon
        self.history = cfg.state_history
        self.use_image = cfg.image_input
        self.use_language = cfg.language_input
        self.absolute_state = cfg.absolute_state
        self.modality_dropout = cfg.modality_dropout
        self.per_hand = cfg.state_tokens == "hand"
        self.joints_per_token = NUM_JOINTS if self.per_hand else 1
        self.num_state_tokens = NUM_STATE_JOINTS // self.joints_per_token
        self.register_buffer("state_mean", state_mean.float().reshape(1, 1, NUM_STATE_JOINTS, 3))
        self.register_buffer("state_std", torch.tensor(float(state_std)))
        # Meters per unit of head output, per future step and joint: the training side's RMS of
        # q_{t+k} - q_t (`delta_scale_from`). A near step moves millimetres, a far one centimetres;
        # so each output unit is ~1 and learns at the same relative rate under Adam. Without data
        # statistics (a unit test): k * step_scale_m, capped.
        if delta_scale is None:
            steps = torch.arange(1, self.horizon + 1, dtype=torch.float32)
            ramp = (cfg.step_scale_m * steps).clamp_max(cfg.max_step_scale_m)
            delta_scale = ramp[:, None].expand(self.horizon, NUM_STATE_JOINTS)
        self.register_buffer(
            "delta_scale", delta_scale.float().reshape(1, self.horizon, NUM_STATE_JOINTS, 1).clone()
        )
        self.patches = PatchEncoder(cfg.image_size, cfg.patch_size, d)
        self.text_proj = nn.Sequential(nn.Linear(text_dim, d), nn.GELU(), nn.Linear(d, d))
        # Per joint: its H history positions relative to q_t, q_t normalized, and its visibility.
        per_joint = 3 * self.history + 3 + 1
        self.state_proj = nn.Sequential(
            nn.Linear(per_joint * self.joints_per_token, d), nn.GELU(), nn.Linear(d, d)
        )
        self.state_embed = nn.Parameter(torch.zeros(1, self.num_state_tokens, d))
        self.type_embed = nn.Parameter(torch.zeros(3, d))
        nn.init.normal_(self.state_embed, std=0.02)
        nn.init.normal_(self.type_embed, std=0.02)
        layer = nn.TransformerEncoderLayer(
            d, cfg.num_heads, dim_feedforward=4 * d, dropout=cfg.dropout, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.num_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d)
        self.head = nn.Sequential(
            nn.Linear(d, d), nn.GELU(), nn.Linear(d, self.joints_per_token * 3 * self.horizon)
        )
        # Start as the constant-position predictor: training only has to learn the motion.
        last = self.head[-1]
        assert isinstance(last, nn.Linear)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)

    def _drop(self, x: torch.Tensor) -> torch.Tensor:
        """Modality dropout: in training, blank a sample's image or language tokens with p, so the
        policy cannot lean on them alone to memorize the few training recordings."""
        if not self.training or self.modality_dropout <= 0:
            return x
        keep = torch.rand(x.shape[0], 1, 1, device=x.device) >= self.modality_dropout
        return x * keep.to(x.dtype)

    def forward(
        self, image: torch.Tensor, text: torch.Tensor, state: torch.Tensor, state_visible: torch.Tensor
    ) -> torch.Tensor:
        """image (B,3,S,S) uint8, text (B,D) prompt embedding, state (B,H,42,3) filled, state_visible
        (B,42) -> predicted positions (B, T, 42, 3) in meters, camera frame."""
        b = state.shape[0]
        q_t = state[:, -1]  # (B, 42, 3)
        rel = (state - q_t[:, None]) / 0.02  # recent motion, ~unit scale
        absolute = (q_t - self.state_mean[:, 0]) / self.state_std
        if not self.absolute_state:  # motion only: where the hands are comes from the image
            absolute = torch.zeros_like(absolute)
        feats = torch.cat(
            [
                rel.permute(0, 2, 1, 3).reshape(b, NUM_STATE_JOINTS, -1),
                absolute,
                state_visible[..., None].float(),
            ],
            dim=-1,
        ).reshape(b, self.num_state_tokens, -1)
        tokens = [self.state_proj(feats) + self.state_embed + self.type_embed[2]]
        if self.use_language:
            tokens.insert(0, self._drop(self.text_proj(text.float())[:, None]) + self.type_embed[1])
        if self.use_image:
            tokens.insert(0, self._drop(self.patches(image)) + self.type_embed[0])
        x = self.norm(self.encoder(torch.cat(tokens, dim=1)))
        out = self.head(x[:, -self.num_state_tokens :])  # (B, tokens, joints_per_token * T * 3)
        delta = out.reshape(b, self.num_state_tokens, self.joints_per_token, self.horizon, 3)
        delta = delta.reshape(b, NUM_STATE_JOINTS, self.horizon, 3).transpose(1, 2)
        return q_t[:, None] + self.delta_scale * delta.float()


def masked_distance(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, scale: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean over visible target joints of |pred - target| (not squared: what AED measures), each step
    and joint over `scale` when given. Its optimum is the median future, not the mean: where a hand
    may stay still or start moving, it does not hedge halfway as the squared error does."""
    m = mask.to(pred.dtype)
    err = pred - target
    if scale is not None:
        err = err / scale
    dist = torch.sqrt((err**2).sum(-1) + 1e-8)  # (B, T, J); eps keeps the gradient finite at 0
    return (dist * m).sum() / m.sum().clamp_min(1.0)


def masked_mse(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, scale: torch.Tensor | None = None
) -> torch.Tensor:
    """Sum over visible target joints of |pred - target|^2, divided by their number (the paper's loss).

    With `scale` (broadcastable to pred, e.g. the model's (1, T, 42, 1) delta_scale) the error is
    measured in units of each step's typical motion, so near and far steps weigh the same."""
    m = mask.to(pred.dtype)
    err = pred - target
    if scale is not None:
        err = err / scale
    sq = (err**2).sum(-1)  # (B, T, J)
    return (sq * m).sum() / m.sum().clamp_min(1.0)


def delta_scale_from(target: torch.Tensor, base: torch.Tensor, mask: torch.Tensor, floor_m: float = 1e-3):
    """(T, 42) RMS over windows of |q_{t+k} - q_t| / sqrt(3) per step and joint, from training windows
    (target (B, T, 42, 3), base (B, 42, 3), mask (B, T, 42)); a joint never seen takes its step's
    mean, and everything is at least `floor_m` so a still joint does not blow up the loss."""
    d2 = ((target - base[:, None]) ** 2).sum(-1) / 3.0  # per axis
    m = mask.to(d2.dtype)
    return delta_scale_from_sums((d2 * m).sum(0), m.sum(0), floor_m)


def delta_scale_from_sums(sum_d2: torch.Tensor, cnt: torch.Tensor, floor_m: float = 1e-3) -> torch.Tensor:
    """`delta_scale_from` given, per step and joint (T, 42), the sum over visible windows of
    |q_{t+k} - q_t|^2 / 3 and their number (the streaming loader accumulates these)."""
    rms = torch.sqrt(sum_d2 / cnt.clamp_min(1.0))
    step_mean = (rms * (cnt > 0)).sum(1, keepdim=True) / (cnt > 0).sum(1, keepdim=True).clamp_min(1)
    rms = torch.where(cnt > 0, rms, step_mean.expand_as(rms))
    return rms.clamp_min(floor_m)
