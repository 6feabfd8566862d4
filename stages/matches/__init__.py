"""The ``matches`` stage: an ensemble of matchers (SIFT, KLT, LightGlue) merged into verified tracks."""
