"""File formats: trial.toml, poses.csv, XMALab, MayaCam, Autoscoper, images, meshes."""
