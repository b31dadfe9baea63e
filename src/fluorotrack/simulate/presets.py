"""Named simulation presets: which bones move, how, for how many frames, in what field."""

from __future__ import annotations

from dataclasses import dataclass

from fluorotrack.errors import InputError

#: The spine segment of the real CT, top to bottom (chain order: L2 is the root).
SPINE4 = ("T11", "T12", "L1", "L2")


@dataclass(frozen=True)
class Preset:
    """A simulation preset.

    Attributes
    ----------
    name : str
    description : str
    moving : tuple of str
        Bones that move (top to bottom); empty for calibration only.
    hidden : tuple of str
        Bones removed from the CT (filled with soft tissue).
    motion : str
        ``static``, ``dynamic`` or ``fast``.
    n_frames : int
        Default number of frames.
    fov : str
        Default field of view, ``limb`` or ``thorax``.
    frame_rate : float
        Frames per second written to the trial.
    realistic : bool
        Images made the way real radiographs differ from the CT (docs/simulator.md, "The
        -real presets"): the whole body, finer perturbed bones, physical contrast, scatter,
        an image-intensifier-like chain, the simulator's own ray caster, steel beads.
    """

    name: str
    description: str
    moving: tuple[str, ...]
    hidden: tuple[str, ...]
    motion: str
    n_frames: int
    fov: str = "limb"
    frame_rate: float = 15.0
    realistic: bool = False


PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        Preset("spine4-static", "T11-L2 articulated, 5 independent static positions",
               SPINE4, (), "static", 5),
        Preset("spine4-dynamic", "T11-L2 articulated, smooth sway and flexion-extension",
               SPINE4, (), "dynamic", 36),
        Preset("spine4-fast", "T11-L2 articulated, large motion between frames (6-10 mm, 5-8 deg)",
               SPINE4, (), "fast", 12),
        Preset("single-L1", "L1 alone (T11, T12, L2 removed), 5 static positions",
               ("L1",), ("T11", "T12", "L2"), "static", 5),
        Preset("spine4-static-real", "T11-L2 articulated, 5 static positions, images made "
               "like real radiographs (body, scatter, image intensifier)", SPINE4, (), "static",
               5, fov="thorax", realistic=True),
        Preset("spine4-dynamic-real", "T11-L2 articulated, smooth sway and flexion-extension, "
               "images made like real radiographs", SPINE4, (), "dynamic", 36, fov="thorax",
               realistic=True),
        Preset("calibration", "calibration objects only (L-frame, bar, bead cube) over the CT",
               (), (), "static", 0),
    )
}


def get_preset(name: str) -> Preset:
    """Return a preset by name (InputError naming the choices otherwise)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(
            f"preset: unknown {name!r}; choose one of {', '.join(PRESETS)}"
        ) from None
