"""Evaluating the object network and the refinement: F-scores, ceilings, simulation (`ihoi eval*`)."""
