"""Kinematics reports: joint angles, plots, overlays, exports, index.html."""
