"""Experiments: one module per figure of the paper, each a command that writes its data and its figure."""
