"""Image processing: edges, segment filters, template matching, DRR ray casting."""
