"""Options of a tracking run: predictor, template and status settings, the frame range.

:class:`TrackingOptions` is the ``[tracking]`` table of a trial; :func:`registration_table`
the one merge of its ``[registration]`` table with the recommended settings;
:func:`parse_frames` / :func:`frame_order` the frames a run visits.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from fluorotrack.errors import InputError
from fluorotrack.registration.solve import RECOMMENDED_SETTINGS
from fluorotrack.tracking.group_motion import GroupOptions
from fluorotrack.tracking.motion_search import ShiftOptions
from fluorotrack.tracking.predict import TemplateOptions
from fluorotrack.tracking.refine import RefineOptions
from fluorotrack.tracking.status import StatusRules

#: Predictor choices of a run (``[tracking] predictor`` or ``--predictor``).
PREDICTORS = ("template", "velocity", "previous")

#: Across failed frames the template search window grows with the gap, up to this factor.
MAX_SEARCH_SCALE = 4

#: ``[tracking] recovery`` choices: re-find ``flagged`` bones (failed or low-score), only
#: ``failed`` ones, or none (``off``): :mod:`fluorotrack.tracking.recovery`.
RECOVERY_MODES = ("flagged", "failed", "off")


@dataclass(frozen=True)
class TrackingOptions:
    """Settings of a tracking run (the trial's ``[tracking]`` table).

    Attributes
    ----------
    predictor : str
        ``"template"`` (templates, falling back to constant velocity), ``"velocity"``
        (constant velocity only) or ``"previous"`` (each frame starts from the last result,
        the paper's plain frame-by-frame registration).
    n_landmarks : int
        Landmarks picked per bone when the trial gives none.
    template : TemplateOptions
        Template sizes and thresholds (keys ``template_px``, ``search_px``,
        ``min_correlation``, ``max_reprojection_px``, ``max_residual_mm``,
        ``min_landmarks``).
    status : StatusRules
        Status thresholds (keys ``low_ratio``, ``fail_ratio``, ``min_score``,
        ``max_translation_mm``, ``max_rotation_deg``, ``min_edge_pixels``).
    recovery : str
        Which flagged bones are registered again from the recovery hypotheses:
        :data:`RECOVERY_MODES`.
    shift : ShiftOptions
        The whole-bone search for large motion (keys ``shift``, ``shift_min_mm``,
        ``shift_first_mm``, ``shift_min_correlation``, ``shift_apply_mm``:
        :mod:`fluorotrack.tracking.motion_search`).
    group : GroupOptions
        The group search for large motion (keys ``group``, ``group_min_mm``,
        ``group_first_mm``, ``group_factor``, ``group_min_deg``:
        :mod:`fluorotrack.tracking.group_motion`).
    hold : bool
        Hold a bone whose score collapsed at its prediction, where the images around it
        changed, at its prediction and register the others again with it fixed
        (:mod:`fluorotrack.tracking.hold`).
    hold_max_correlation : float
        The image evidence of holding: the bone's pixels in its last good frame and at
        its prediction correlate below this in some view
        (:func:`~fluorotrack.tracking.hold.image_correlation`).
    refine : RefineOptions
        The temporal refinement after tracking (keys ``refine``, ``refine_weight``,
        ``refine_mm``, ``refine_deg``, ``refine_window``, ``refine_outlier_mm``,
        ``refine_outlier_deg``, ``refine_sweeps``: :mod:`fluorotrack.tracking.refine`).
    """

    predictor: str = "template"
    n_landmarks: int = 8
    template: TemplateOptions = field(default_factory=TemplateOptions)
    status: StatusRules = field(default_factory=StatusRules)
    recovery: str = "failed"
    shift: ShiftOptions = field(default_factory=ShiftOptions)
    group: GroupOptions = field(default_factory=GroupOptions)
    hold: bool = True
    hold_max_correlation: float = 0.5
    refine: RefineOptions = field(default_factory=RefineOptions)

    def __post_init__(self) -> None:
        if self.recovery not in RECOVERY_MODES:
            raise InputError(f"[tracking] recovery: {self.recovery!r} is not one of "
                             f"{', '.join(RECOVERY_MODES)}")
        if self.predictor not in PREDICTORS:
            raise InputError(
                f"[tracking] predictor: {self.predictor!r} is not one of {', '.join(PREDICTORS)}"
            )
        if not isinstance(self.hold, bool):
            raise InputError(f"[tracking] hold: expected true or false, got {self.hold!r}")
        if not -1.0 <= self.hold_max_correlation <= 1.0:
            raise InputError("[tracking] hold_max_correlation: expected a value in [-1, 1], "
                             f"got {self.hold_max_correlation!r}")
        if self.n_landmarks < 3:
            raise InputError(f"[tracking] n_landmarks: need at least 3, got {self.n_landmarks}")

    @classmethod
    def from_mapping(
        cls, table: Mapping[str, Any] | None, *, source: str = "[tracking]"
    ) -> TrackingOptions:
        """Build options from a flat table (the trial's ``[tracking]``).

        Parameters
        ----------
        table : mapping or None
            Keys of this class, :class:`TemplateOptions` and :class:`StatusRules`.
        source : str, optional
            Named in error messages.

        Returns
        -------
        TrackingOptions
        """
        table = dict(table or {})
        own = {"predictor", "n_landmarks", "recovery", "hold", "hold_max_correlation"}
        tpl_keys = {f.name for f in fields(TemplateOptions)}
        status_keys = {f.name for f in fields(StatusRules)}
        shift_keys = {f.name for f in fields(ShiftOptions)}
        refine_keys = {f.name for f in fields(RefineOptions)}
        group_keys = {f.name for f in fields(GroupOptions)}
        unknown = sorted(set(table) - own - tpl_keys - status_keys - shift_keys - refine_keys
                         - group_keys)
        if unknown:
            raise InputError(f"{source}: unknown key(s) {', '.join(unknown)}")
        try:
            template = TemplateOptions(**{k: v for k, v in table.items() if k in tpl_keys})
            status = StatusRules(**{k: v for k, v in table.items() if k in status_keys})
            shift = ShiftOptions(**{k: v for k, v in table.items() if k in shift_keys})
            refine = RefineOptions(**{k: v for k, v in table.items() if k in refine_keys})
            group = GroupOptions(**{k: v for k, v in table.items() if k in group_keys})
            return cls(template=template, status=status, shift=shift, refine=refine, group=group,
                       **{k: v for k, v in table.items() if k in own})
        except (TypeError, ValueError) as exc:
            raise InputError(f"{source}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """Flat plain-dict form (the keys of :meth:`from_mapping`)."""
        return {"predictor": self.predictor, "n_landmarks": self.n_landmarks,
                "recovery": self.recovery, "hold": self.hold,
                "hold_max_correlation": self.hold_max_correlation, **asdict(self.template),
                **asdict(self.status), **asdict(self.shift), **asdict(self.group),
                **asdict(self.refine)}


def registration_table(trial: Any, similarity: str | None = None, *,
                       defaults: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Return the ``[registration]`` settings that ``register`` and ``track`` use for a trial.

    The trial's table; a ``similarity`` given here replaces its similarity; when neither
    names one, ``defaults`` fill the keys the table leaves out: tracking's
    :data:`~fluorotrack.registration.options.RECOMMENDED_SETTINGS` unless given
    (:func:`fluorotrack.pipeline.register.register_trial` gives
    :func:`~fluorotrack.registration.options.recommended_settings` of the trial). The one
    place of this merge.
    """
    table = dict((trial.options or {}).get("registration", {}) or {})
    if similarity is not None:
        table["similarity"] = similarity
    elif "similarity" not in table:
        table = {**(RECOMMENDED_SETTINGS if defaults is None else defaults), **table}
    return table


def parse_frames(text: str | None, n_frames: int) -> tuple[int, int]:
    """Return ``(start, stop)`` of a ``--frames`` range, ``0 <= start < stop <= n_frames``.

    The syntax (``K``, ``A:B``, negative values from the end) is that of the one parser,
    :func:`fluorotrack.io.frame_range.parse_frame_range`.
    """
    from fluorotrack.io.frame_range import parse_frame_range

    frames = parse_frame_range(text, n_frames)
    return frames.start, frames.stop


def frame_order(start: int, stop: int, *, reverse: bool = False) -> list[int]:
    """Frames visited by a run over ``[start, stop)``: forwards, or backwards from ``stop - 1``."""
    order = list(range(start, stop))
    return order[::-1] if reverse else order
