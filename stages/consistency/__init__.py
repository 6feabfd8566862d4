"""The consistency stage: multi-view depth-consistency valid masks."""
