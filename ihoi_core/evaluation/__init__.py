"""Evaluating the object network and the refinement: F-scores, ceilings, simulation.

The commands are `ihoi eval`, `eval-refine`, `eval-refine-truth` and `eval-ceiling`.
"""
