"""The ``export`` stage: the unified layout, WebDataset shards and a COLMAP model per accepted clip."""
