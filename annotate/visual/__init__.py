"""Looking at a workdir: the 3D viewer (rerun) and the static run report."""
