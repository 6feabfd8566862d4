"""The ``sfm`` stage: COLMAP database from our correspondences, pycolmap mapping, checks, scene export."""
