"""The quality classifier's training corpus: real pipeline outputs on synthetic and real clips with ground
truth, each labelled by its accuracy (``annotate classifier corpus``)."""
