"""Calibration of the biplanar system from images of bead objects."""
