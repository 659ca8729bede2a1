"""Policy configuration: one frozen dataclass, one field per ablation axis.

Every row of the paper's Table 3 / Table 10 is a single :class:`PolicyConfig`:

========================  ==========================================================
field                     values (default first)
========================  ==========================================================
``fusion``                ``routed`` (ours: post-backbone gated cross-attn + routing),
                          ``none`` (RGB only, no event module is built),
                          ``unified`` (event tokens concatenated into the backbone
                          input sequence), ``adapter`` (projected event patch
                          features added to the RGB patch tokens before the backbone)
``queries``               ``full``, ``no_common`` (no Q_c), ``no_event`` (no Q_e)
``event_repr``            ``prei`` (C_e = 3), ``time_surface`` (C_e = 2), ``count`` (C_e = 2)
``aux``                   ``full`` (masked L_evt + L_deriv), ``none`` (no event head,
                          action loss only), ``no_mask`` (aux losses with M = 1)
========================  ==========================================================

Named sizes (:func:`get_config`): ``tiny`` (CPU, minutes), ``small`` (~25 M params)
and ``base`` (~100 M params).  Their event heads use sub-pixel upsampling
(``event_head_upsample="subpixel"``): on an H100 the ConvTranspose decoder at full resolution
took 42 % of the base train step (``experiments/bench_model.py --breakdown``, BENCHMARKS.md).
``tiny`` and ``small`` also use a 4x4 sub-pixel output (``event_head_final_scale=4``: small's
step 28.8 -> 18.1 ms); ``base`` keeps x2 stages to full resolution (``1``), the fastest base
step measured (33.3 ms vs 56.0 ms with the 4x4 output, an unexplained cuDNN case to profile).
``deconv`` remains available.  Sizes are counted by :func:`eventvla_jax.model.param_count`.

``attention_impl`` is a speed knob, not an ablation axis: ``einsum`` (default; float32 logits and
softmax), ``xla`` or ``cudnn`` (``jax.nn.dot_product_attention``; cuDNN's fused kernel needs a CUDA
GPU, bf16/fp16 compute and ``dropout == 0``).  It is recorded with a checkpoint like every field.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from ..config_base import OMIT_DEFAULT, JsonConfig
from ..events.source import EVENT_CAMERAS

FUSIONS = ("routed", "none", "unified", "adapter")
QUERIES = ("full", "no_common", "no_event")
EVENT_REPRS = ("prei", "time_surface", "count")
AUX_MODES = ("full", "none", "no_mask")
DTYPES = ("float32", "bfloat16", "float16")
UPSAMPLERS = ("deconv", "subpixel")
ATTENTION_IMPLS = ("einsum", "xla", "cudnn")  # attention cores (layers.Attention)
EVENT_CHANNELS = {"prei": 3, "time_surface": 2, "count": 2}


def _choice(name: str, value: Any, valid: tuple[str, ...]) -> None:
    if value not in valid:
        raise ValueError(f"PolicyConfig.{name}={value!r} is not valid; expected one of {list(valid)}")


def check_attention_impl(impl: str, dtype, dropout: float, *, device: bool = True) -> None:
    """ValueError for an attention core (``ATTENTION_IMPLS``) this setting cannot run: an unknown
    name, attention dropout with a fused core, cuDNN without bf16/fp16 compute or (``device``)
    without a CUDA GPU as the default backend.  Called by the config and by ``layers.Attention``."""
    if impl not in ATTENTION_IMPLS:
        raise ValueError(f"unknown attention impl {impl!r}; expected one of {ATTENTION_IMPLS}")
    if impl != "einsum" and dropout > 0:
        raise ValueError(f"attention_impl={impl!r} has no attention dropout; use 'einsum' with dropout={dropout}")
    if impl == "cudnn":
        if jnp.dtype(dtype) not in (jnp.dtype(jnp.bfloat16), jnp.dtype(jnp.float16)):
            raise ValueError(f"attention_impl='cudnn' needs dtype bfloat16 or float16, not {jnp.dtype(dtype).name}")
        if device and jax.default_backend() != "gpu":
            raise ValueError(f"attention_impl='cudnn' needs a CUDA GPU; the default backend is "
                             f"{jax.default_backend()!r}")


def _dtype_name(name: str, value: Any) -> str:
    try:
        s = jnp.dtype(value).name
    except TypeError as e:
        raise ValueError(f"PolicyConfig.{name}={value!r} is not a dtype; expected one of {list(DTYPES)}") from e
    if s not in DTYPES:
        raise ValueError(f"PolicyConfig.{name}={value!r} is not supported; expected one of {list(DTYPES)}")
    return s


@dataclasses.dataclass(frozen=True)
class PolicyConfig(JsonConfig):
    """Hyper-parameters of :class:`EventVLAPolicy` and of its training losses.

    Shapes: images ``(B, image_size, image_size, 3)``; event history
    ``(B, history_len, image_size, image_size, event_channels)``; action chunk
    ``(B, chunk_len, action_dim)``; instruction tokens ``(B, L)`` with ``L <= max_text_len``.
    Hashable, so it can be a static argument of ``jax.jit``.
    """

    # --- ablation axes (Table 3 / Table 10) ---
    fusion: str = "routed"
    queries: str = "full"
    event_repr: str = "prei"
    aux: str = "full"
    # where the event camera sits (events.source.EVENT_CAMERAS): "agentview" (the paper's, default) or "wrist"
    # (a deviation: the DVS moves with the gripper; needs use_wrist, stage 2 distils from the wrist view)
    event_camera: str = dataclasses.field(default="agentview", metadata=OMIT_DEFAULT)
    # --- data layout ---
    image_size: int = 128
    patch_size: int = 16
    use_wrist: bool = False
    # control: the policy gets no image (RGB and wrist replaced by zeros before the vision encoder, in training
    # and at evaluation); with fusion="none" it sees proprio + language only, with events proprio + language + events
    blind: bool = dataclasses.field(default=False, metadata=OMIT_DEFAULT)
    proprio_dim: int = 8
    action_dim: int = 7
    chunk_len: int = 8  # K
    history_len: int = 8  # T_h (PREI frames)
    vocab_size: int = 512
    max_text_len: int = 32
    # --- backbone (the "pretrained VLA") ---
    width: int = 384  # d
    num_layers: int = 8  # language-model transformer blocks
    vision_layers: int = 4  # ViT blocks of the RGB patch encoder
    num_heads: int = 6
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    # --- learnable queries ---
    n_common: int = 4
    n_action: int = 4
    n_event: int = 4
    # --- LoRA on the backbone's q, k, v, o and MLP projections (0 = none) ---
    lora_rank: int = 32
    lora_alpha: float = 32.0
    # --- event pathway ---
    event_width: int = 256  # width of the event encoder before W_e
    event_layers: int = 4
    event_heads: int = 4
    fusion_heads: int = 6  # heads of the gated cross-attention
    gate_bias_init: float = 0.0
    adapter_dim: int = 96  # bottleneck of the RGB/event adapter (fusion="adapter")
    # --- heads ---
    action_hidden: int = 512
    event_head_dim: int = 128  # channels of the first deconvolution stage
    event_head_stop_action_grad: bool = True
    event_head_upsample: str = "deconv"  # x2 stages: "deconv" (ConvTranspose 4x4/2) or "subpixel" (conv 3x3 -> depth-to-space)
    event_head_final_scale: int = 1  # output conv predicts s*s*3 channels at 1/s resolution + depth-to-space
    # --- losses (Eq. 9-12) ---
    lambda_evt: float = 0.1
    lambda_deriv: float = 0.3
    aux_warmup_steps: int = 5000
    mask_dilate_px: int = 2
    loss_eps: float = 1e-6
    # --- numerics ---
    dtype: str = "float32"  # compute dtype
    param_dtype: str = "float32"  # master weights
    # attention core of every attention layer: "einsum" (default), "xla" or "cudnn"
    # (jax.nn.dot_product_attention; cuDNN's fused kernel: CUDA GPU, bf16/fp16, dropout 0)
    attention_impl: str = "einsum"

    def __post_init__(self):
        _choice("fusion", self.fusion, FUSIONS)
        _choice("queries", self.queries, QUERIES)
        _choice("event_repr", self.event_repr, EVENT_REPRS)
        _choice("aux", self.aux, AUX_MODES)
        _choice("event_camera", self.event_camera, EVENT_CAMERAS)
        _choice("event_head_upsample", self.event_head_upsample, UPSAMPLERS)
        _choice("attention_impl", self.attention_impl, ATTENTION_IMPLS)
        object.__setattr__(self, "dtype", _dtype_name("dtype", self.dtype))
        object.__setattr__(self, "param_dtype", _dtype_name("param_dtype", self.param_dtype))
        positive = (
                "image_size", "patch_size", "proprio_dim", "action_dim", "chunk_len", "history_len",
                "vocab_size", "max_text_len", "width", "num_layers", "num_heads", "n_action",
                "event_width", "event_layers", "event_heads", "fusion_heads", "adapter_dim",
                "action_hidden", "event_head_dim",
        )
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"PolicyConfig.{name} must be a positive int, got {v!r}")
        for name in ("vision_layers", "n_common", "n_event", "lora_rank", "aux_warmup_steps", "mask_dilate_px"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"PolicyConfig.{name} must be a non-negative int, got {v!r}")
        if self.image_size % self.patch_size:
            raise ValueError(f"image_size={self.image_size} must be a multiple of patch_size={self.patch_size}")
        if self.patch_size & (self.patch_size - 1):
            raise ValueError(f"patch_size={self.patch_size} must be a power of two (the event head upsamples by 2)")
        for w, h, name in ((self.width, self.num_heads, "num_heads"), (self.width, self.fusion_heads, "fusion_heads"),
                                              (self.event_width, self.event_heads, "event_heads")):
            if w % h:
                raise ValueError(f"{name}={h} must divide the width {w}")
        fs = self.event_head_final_scale
        if isinstance(fs, bool) or not isinstance(fs, int) or fs < 1 or fs & (fs - 1) or fs > self.patch_size:
            raise ValueError(f"event_head_final_scale must be a power of two in [1, patch_size={self.patch_size}], "
                             f"got {fs!r}")
        if self.vocab_size < 2:
            raise ValueError(f"vocab_size must be >= 2 (<pad>, <unk>), got {self.vocab_size}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        check_attention_impl(self.attention_impl, self.dtype, self.dropout, device=False)
        if self.mlp_ratio <= 0 or self.lora_alpha <= 0:
            raise ValueError(f"mlp_ratio and lora_alpha must be > 0, got {self.mlp_ratio}, {self.lora_alpha}")
        if self.lambda_evt < 0 or self.lambda_deriv < 0 or self.loss_eps <= 0:
            raise ValueError("lambda_evt, lambda_deriv must be >= 0 and loss_eps > 0, got "
                                              f"{self.lambda_evt}, {self.lambda_deriv}, {self.loss_eps}")
        if self.queries == "no_common" or self.n_common == 0:
            if self.num_event_queries == 0 and self.aux != "none":
                raise ValueError("the event head needs common or event queries; got queries="
                                                  f"{self.queries!r}, n_common={self.n_common}, n_event={self.n_event}")
        if not isinstance(self.blind, bool):
            raise ValueError(f"PolicyConfig.blind must be a bool, got {self.blind!r}")
        if self.event_camera == "wrist" and not self.use_wrist:
            raise ValueError("PolicyConfig.event_camera='wrist' needs use_wrist=True (stage 2 distils the event "
                             "encoder from the wrist view's RGB features)")
        if self.fusion == "none" and self.aux != "none":
            raise ValueError(f"fusion='none' (RGB only) builds no event module, so aux must be 'none', got {self.aux!r}")

    # --- derived quantities ---
    @property
    def event_channels(self) -> int:
        """C_e, channels of one frame of the event history."""
        return EVENT_CHANNELS[self.event_repr]

    @property
    def grid_size(self) -> int:
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        """P, patches per image (identical for RGB and event grids)."""
        return self.grid_size**2

    @property
    def num_common_queries(self) -> int:
        return 0 if self.queries == "no_common" else self.n_common

    @property
    def num_action_queries(self) -> int:
        return self.n_action

    @property
    def num_event_queries(self) -> int:
        return 0 if self.queries == "no_event" else self.n_event

    @property
    def num_visual_tokens(self) -> int:
        return self.num_patches * (2 if self.use_wrist else 1)

    @property
    def has_events(self) -> bool:
        return self.fusion != "none"

    @property
    def has_event_head(self) -> bool:
        return self.aux != "none"

    @property
    def compute_dtype(self):
        return jnp.dtype(self.dtype)

    @property
    def weight_dtype(self):
        return jnp.dtype(self.param_dtype)

    def context_len(self, text_len: int) -> int:
        """Length T of Z_lm = [Z_v; z_s; Z_l; Z_a0] for ``text_len`` language tokens."""
        return self.num_visual_tokens + 1 + text_len + self.chunk_len


_SIZES: dict[str, dict[str, Any]] = {
        # Trains on a CPU in minutes: 32x32 images, 16 patches, width 64.
        "tiny": dict(
                image_size=32, patch_size=8, vocab_size=128, max_text_len=16, width=64, num_layers=2,
                vision_layers=1, num_heads=4, n_common=2, n_action=2, n_event=2, lora_rank=4, lora_alpha=8.0,
                event_width=64, event_layers=1, event_heads=4, fusion_heads=4, adapter_dim=32, action_hidden=128,
                event_head_dim=32, aux_warmup_steps=100, event_head_upsample="subpixel", event_head_final_scale=4,
        ),
        # ~25 M parameters (fusion="routed", LoRA rank 32 included).
        "small": dict(
                image_size=128, patch_size=16, vocab_size=512, max_text_len=32, width=384, num_layers=6,
                vision_layers=4, num_heads=6, n_common=4, n_action=4, n_event=4, lora_rank=32, lora_alpha=32.0,
                event_width=256, event_layers=3, event_heads=4, fusion_heads=6, adapter_dim=96, action_hidden=512,
                event_head_dim=128, event_head_upsample="subpixel", event_head_final_scale=4,
        ),
        # ~100 M parameters.
        "base": dict(
                image_size=128, patch_size=16, vocab_size=512, max_text_len=32, width=768, num_layers=8,
                vision_layers=4, num_heads=12, n_common=8, n_action=8, n_event=8, lora_rank=32, lora_alpha=32.0,
                event_width=384, event_layers=4, event_heads=6, fusion_heads=12, adapter_dim=192, action_hidden=1024,
                event_head_dim=256, event_head_upsample="subpixel", event_head_final_scale=1,
        ),
}

SIZES = tuple(_SIZES)


def get_config(name: str = "tiny", **overrides) -> PolicyConfig:
    """Named size (``tiny``, ``small``, ``base``) plus field overrides -> frozen :class:`PolicyConfig`.

    ``fusion="none"`` without an explicit ``aux`` implies ``aux="none"`` (there is no event head
    in the RGB-only model).  Unknown sizes, fields or values raise ``ValueError``.
    """
    if name not in _SIZES:
        raise ValueError(f"unknown config size {name!r}; expected one of {list(_SIZES)}")
    kw = dict(_SIZES[name])
    if overrides.get("fusion") == "none" and "aux" not in overrides:
        overrides = dict(overrides, aux="none")
    names = {f.name for f in dataclasses.fields(PolicyConfig)}
    bad = sorted(set(overrides) - names)
    if bad:
        raise ValueError(f"unknown PolicyConfig fields {bad}; valid fields are {sorted(names)}")
    kw.update(overrides)
    return PolicyConfig(**kw)
