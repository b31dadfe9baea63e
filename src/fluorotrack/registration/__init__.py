"""Model-to-image registration of one frame: contours, similarity, penalties, optimisers."""
