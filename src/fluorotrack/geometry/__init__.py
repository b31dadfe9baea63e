"""Pure geometry and maths: rigid transforms, Euler angles, cameras, triangulation. No I/O."""
