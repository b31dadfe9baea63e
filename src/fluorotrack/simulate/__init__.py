"""Biplanar fluoroscopy simulator: articulated DRR trials with known truth from a CT."""
