"""Entry points of the pipeline: CLI, runner and executors, evaluation, synthetic scenes, trainer."""

__version__ = "0.1.0"
