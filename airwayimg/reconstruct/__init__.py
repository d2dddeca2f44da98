"""Reconstruction stages, one module each, composed in order by :mod:`.pipeline`."""
