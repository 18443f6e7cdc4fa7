"""Self-supervised training: recipes, the two stages, checkpoints, logs, DDP."""

from catpose.train.checkpoints import load_checkpoint, save_checkpoint
from catpose.train.config import TrainConfig, apply_overrides, load_config, save_config
from catpose.train.distributed import DistributedContext, init_distributed
from catpose.train.stages import DeformStage, RegisterStage
from catpose.train.trainer import TrainingError, TrainResult, train_stage

__all__ = [
    "load_checkpoint",
    "save_checkpoint",
    "TrainConfig",
    "apply_overrides",
    "load_config",
    "save_config",
    "DistributedContext",
    "init_distributed",
    "DeformStage",
    "RegisterStage",
    "TrainingError",
    "TrainResult",
    "train_stage",
]
