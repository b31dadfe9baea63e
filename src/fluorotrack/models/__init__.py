"""Bone models from CT: volume reading, segmentation, meshing, SDFs, anatomical frames."""
