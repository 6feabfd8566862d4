"""The ``quality`` stage: geometric features of a reconstruction and the classifier's verdict."""
