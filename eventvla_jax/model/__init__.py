"""Event-VLA policy in Flax NNX (Sec. 3 of the paper).

Quick use::

    from flax import nnx
    from eventvla_jax.model import get_config, EventVLAPolicy, synthetic_batch
    cfg = get_config("tiny", fusion="routed")
    model = EventVLAPolicy(cfg, rngs=nnx.Rngs(0))
    out = model(synthetic_batch(cfg, jax.random.key(0), 2), use_events=True)   # PolicyOutput
"""

from .backbone import Backbone, Queries
from .config import AUX_MODES, EVENT_REPRS, FUSIONS, QUERIES, SIZES, PolicyConfig, get_config
from .event_encoder import EventEncoder
from .heads import ActionHead, EventHead
from .interface import EventAdapter, EventTokenInput, GatedCrossAttention, Routed, route
from .language import PAD_ID, UNK_ID, TextEmbed, WordTokenizer, split_words
from .layers import Attention, Block, LoRALinear, MLP, Transformer
from .lora import lora_layers, merge_lora
from .policy import (BACKBONE_MODULES, NEW_MODULES, STAGES, Batch, EventVLAPolicy, PolicyFeatures, PolicyOutput,
                     abstract_policy, backbone_filter, count_params, frozen_filter, param_count, synthetic_batch,
                     trainable_filter)
from .vision import PatchEmbed, VisionEncoder, patchify

__all__ = [
    "AUX_MODES", "EVENT_REPRS", "FUSIONS", "QUERIES", "SIZES", "STAGES", "NEW_MODULES", "BACKBONE_MODULES",
    "PolicyConfig", "get_config", "EventVLAPolicy", "Batch", "PolicyOutput", "PolicyFeatures", "synthetic_batch",
    "trainable_filter", "frozen_filter", "backbone_filter", "param_count", "count_params", "abstract_policy",
    "WordTokenizer", "split_words", "PAD_ID", "UNK_ID",
    "Backbone", "Queries", "VisionEncoder", "PatchEmbed", "patchify", "TextEmbed", "EventEncoder",
    "GatedCrossAttention", "EventTokenInput", "EventAdapter", "Routed", "route", "ActionHead", "EventHead",
    "LoRALinear", "Attention", "MLP", "Block", "Transformer", "merge_lora", "lora_layers",
]
