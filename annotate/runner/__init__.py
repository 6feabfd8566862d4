"""Running stages over clips: planning from manifests, task execution, and the local / Ray executors."""
