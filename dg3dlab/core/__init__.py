"""The floor under everything: one-line user errors, atomic writes, provenance, what the hardware
computes fast, data-parallel processes, checkpoint files and the training loop both stages share.

Nothing here knows about shapes, models or the paper.
"""
