"""The one typed configuration of a policy training run; every run stores it beside its weights."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.records import DEFAULT_DATA_DIR

EVAL_HORIZONS: tuple[int, ...] = (8, 16, 32, 64)  # frames at 15 fps, as in the paper
Ablation = Literal["none", "no-text", "no-image", "shuffled-text"]
ABLATIONS: tuple[str, ...] = ("no-text", "no-image", "shuffled-text")


class TrainConfig(BaseModel):
    """Data, model, optimisation and evaluation settings of one run."""

    model_config = ConfigDict(extra="forbid")

    data_dir: str = DEFAULT_DATA_DIR
    # Held-out recordings are the warehouse's `splits` table (PlatformConfig.split_by), nothing here.
    sources: list[str] | None = Field(default=None, description="train on these sources only")
    # Data
    fps: float = Field(default=15.0, gt=0, description="resampling rate (by time)")
    max_gap_s: float = Field(
        default=0.1, gt=0, description="interpolate only between source frames at most this far apart"
    )
    horizon: int = Field(
        default=16, ge=1, description="predicted future steps q_{t+1..t+T}; longer ones are rolled out"
    )
    state_history: int = Field(
        default=8, ge=1, description="states q_{t-h+1..t} fed to the policy (1 = the paper's q_t only)"
    )
    image_size: int = Field(default=64, ge=8, description="square RGB input, pixels")
    prompt_lookahead_s: float = Field(
        default=1.0,
        ge=0,
        description="between primitives, prompt with the next one if it starts within this (0: the task)",
    )
    data_fraction: float = Field(
        default=1.0, gt=0, le=1, description="train on this fraction of the training windows (seeded)"
    )
    text_encoder: Literal["minilm", "hash"] = "minilm"
    text_dim: int = Field(default=384, ge=8, description="hash encoder width (MiniLM is 384)")
    # Model
    patch_size: int = Field(default=16, ge=2)
    state_tokens: Literal["joint", "hand"] = Field(
        default="hand", description="one state token per hand (fast) or per joint"
    )
    d_model: int = Field(default=64, ge=16)
    num_layers: int = Field(default=2, ge=1)
    num_heads: int = Field(default=4, ge=1)
    dropout: float = Field(default=0.0, ge=0, lt=1)
    modality_dropout: float = Field(default=0.0, ge=0, lt=1, description="p of blanking image/language")
    step_scale_m: float = Field(default=0.004, gt=0, description="output scale of future step k: k * this")
    max_step_scale_m: float = Field(default=0.1, gt=0, description="cap of the per-step output scale")
    use_image: bool = True
    use_language: bool = True
    absolute_state: bool = Field(default=True, description="feed q_t itself, not only its recent motion")
    ablation: Ablation = Field(
        default="none",
        description="no-text / no-image: drop that input; shuffled-text: each window gets another's prompt",
    )
    mirror_augment: bool = Field(
        default=True,
        description="train on each window's mirror image too: hands swapped, x negated, image flipped, "
        "left/right swapped in the prompt",
    )
    ema_decay: float = Field(
        default=0.0, ge=0, lt=1, description="keep an exponential moving average of the weights (0: off)"
    )
    loss: Literal["distance", "normalized", "meters"] = Field(
        default="distance",
        description="distance: Euclidean error (what AED measures) per step and joint over that "
        "step's typical motion; normalized: the squared error so scaled; meters: the paper's masked MSE",
    )
    # Optimisation
    steps: int = Field(default=1000, ge=1)
    batch_size: int = Field(default=32, ge=1)
    lr: float = Field(default=1e-3, gt=0)
    weight_decay: float = Field(default=0.01, ge=0)
    warmup_steps: int = Field(default=20, ge=0)
    grad_clip: float = Field(default=1.0, gt=0)
    seed: int = 0
    device: str = Field(default="cpu", description="cpu, cuda, cuda:N or auto")
    amp: bool = Field(default=True, description="bfloat16 autocast on CUDA (ignored on the CPU)")
    num_threads: int | None = Field(
        default=1,
        description="torch CPU threads; 1 because the small model gains little and a shared CPU thrashes",
    )
    log_every: int = Field(default=25, ge=1)
    # Evaluation
    eval_horizons: list[int] = Field(default_factory=lambda: list(EVAL_HORIZONS))
    eval_stride: int = Field(default=4, ge=1, description="frames between held-out window starts")
    eval_batch_size: int = Field(default=256, ge=1)
    # Data loader (training/stream.py, training/loaders.py)
    loader: Literal["memory", "stream"] = Field(
        default="memory",
        description="memory: every recording resampled in RAM (fastest on small warehouses); "
        "stream: recordings streamed from the Parquet files through a shuffle buffer (bounded memory)",
    )
    stream_buffer_recordings: int = Field(
        default=64, ge=1, description="stream loader: resampled recordings held at once (the shuffle buffer)"
    )
    debug_windows_dir: str | None = Field(
        default=None, description="test aid: every rank writes the windows it trained on here, per step"
    )
    stream_buffer_frames: int = Field(
        default=30_000,
        ge=1,
        description="stream loader: no new recordings read while this many resampled frames are held",
    )

    @property
    def language_input(self) -> bool:
        return self.use_language and self.ablation != "no-text"

    @property
    def image_input(self) -> bool:
        return self.use_image and self.ablation != "no-image"

    @model_validator(mode="after")
    def _consistent(self) -> TrainConfig:
        if self.image_size % self.patch_size:
            raise ValueError(
                f"image_size {self.image_size} is not a multiple of patch_size {self.patch_size}"
            )
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} is not a multiple of num_heads {self.num_heads}")
        if self.text_encoder == "minilm" and self.text_dim != 384:
            raise ValueError("the MiniLM encoder has text_dim 384")
        return self


# Named starting points of a run (`openego train --preset NAME`); explicit options override them.
PRESETS: dict[str, dict] = {
    # What `make demo` trains: a few minutes on 2 CPU cores, on the demo's ~60 recordings.
    "demo": {},
    # The paper's schedule: batch 896, 15k steps, AdamW + cosine, on a seeded 0.1 % of the training
    # windows; the 10 % held-out demonstrations are the warehouse's `splits` (heldout_fraction 0.1,
    # the platform default). A wider model and a 128 px image are our choice, not the paper's.
    "paper": {
        "batch_size": 896,
        "steps": 15000,
        "lr": 3e-4,
        "warmup_steps": 500,
        "weight_decay": 0.05,
        "data_fraction": 0.001,
        "image_size": 128,
        "d_model": 256,
        "num_layers": 4,
        "num_heads": 8,
        "device": "auto",
        "num_threads": None,
        "log_every": 250,
    },
}


def preset_config(name: str, **fields) -> TrainConfig:
    """TrainConfig of preset `name`, with `fields` (non-None) on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    merged = {**PRESETS[name], **{k: v for k, v in fields.items() if v is not None}}
    return TrainConfig.model_validate(merged)
