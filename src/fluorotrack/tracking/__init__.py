"""Tracking a whole trial: prediction between frames, the frame loop, resumable output."""
