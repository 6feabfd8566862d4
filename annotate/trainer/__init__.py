"""The bundled trainer's data side: exported scenes from the unified layout or WebDataset shards."""

from annotate.trainer.data import LayoutSource, SceneSource, ShardSource, TrainerDataError, torch_dataset

__all__ = ["LayoutSource", "SceneSource", "ShardSource", "TrainerDataError", "torch_dataset"]
