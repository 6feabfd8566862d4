"""One module per ``annotate`` sub-command."""
