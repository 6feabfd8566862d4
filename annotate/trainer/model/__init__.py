"""The bundled models: VGGT-Ω (``vggt_omega``) and its building blocks, in our own code, loading released weights."""
