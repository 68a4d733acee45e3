"""Policy architectures, each a LightningModule, and checkpoint loading."""

from dagger_lightning.models.attention import AttentionPolicy, RecurrentAttentionPolicy
from dagger_lightning.models.base import (
    PolicyModule,
    check_checkpoint_matches,
    constructor_arguments,
    load_policy,
    read_checkpoint,
)
from dagger_lightning.models.feedforward import FeedForwardPolicy
from dagger_lightning.models.pilotnet import PilotNetPolicy
from dagger_lightning.models.recurrent import RecurrentPolicy

ARCHITECTURES = {
    "feedforward": FeedForwardPolicy,
    "recurrent": RecurrentPolicy,
    "attention": AttentionPolicy,
    "recurrent_attention": RecurrentAttentionPolicy,
    "pilotnet": PilotNetPolicy,
}

__all__ = [
    "ARCHITECTURES",
    "AttentionPolicy",
    "FeedForwardPolicy",
    "PilotNetPolicy",
    "PolicyModule",
    "RecurrentAttentionPolicy",
    "RecurrentPolicy",
    "check_checkpoint_matches",
    "constructor_arguments",
    "load_policy",
    "read_checkpoint",
]
