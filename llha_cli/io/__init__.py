"""Outputs: result documents (:mod:`.results`), drawings (:mod:`.drawing`) and the COLMAP
database export (:mod:`.colmap`)."""
