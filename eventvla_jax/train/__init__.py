"""Training: losses (Eq. 9-12), the jitted data-parallel step, orbax checkpoints, the run loop,
event-encoder distillation and the three training stages."""

from .checkpoint import CheckpointError, Checkpointer
from .loop import NonFiniteError, train
from .losses import (METRIC_KEYS, action_loss, aux_weights, compute_loss, content_mask, deriv_loss, event_loss,
                     total_loss)
from .optim import TrainConfig, make_optimizer

__all__ = ["METRIC_KEYS", "action_loss", "aux_weights", "compute_loss", "content_mask", "deriv_loss", "event_loss",
           "total_loss", "CheckpointError", "Checkpointer", "NonFiniteError", "train", "TrainConfig", "make_optimizer"]
