"""The mvs stage: dense depth per registered frame (PatchMatch stereo in PyTorch, or COLMAP on CUDA)."""
