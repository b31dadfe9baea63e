"""The frame loop: predict, register, classify, write, frame after frame.

For each frame ``k`` of the run, in tracking order (forwards, or backwards with
``reverse``):

1. **Prediction** of every bone's pose (recorded as ``predictor`` per bone):

   - ``initial``: the first frame of the run, and any frame before the bone's first good
     frame, starts from the trial's ``initial_pose`` (or the poses given to the run).
   - ``template``: templates cut out of the bone's last good frame at its landmarks'
     projections (:func:`~.predict.predict_by_templates`), searched around the
     constant-velocity guess (in a window widened by the number of frames since the last
     good one, at most :data:`MAX_SEARCH_SCALE` times); needs at least three consistent
     matches.
   - ``velocity``: constant velocity from the bone's last two good frames
     (:func:`~.predict.constant_velocity`), scaled by the frame gap, so a failed frame is
     bridged; the fall-back of ``template``.
   - ``previous``: the last good pose, when only one good frame is known.

   When templates give a pose, it is kept only if the motion it implies stays within the
   status rules' physical limits and its score ``S_i`` (Eq. 1, computed on this frame's
   edge images) is at least that of the fall-back guess (``velocity`` or ``previous``);
   otherwise the fall-back is used and the record says so.

2. **Registration** of all bones together from the predictions
   (:class:`fluorotrack.registration.solve.FrameRegistrar`).
3. **Status** per bone (:mod:`.status`): ``ok``, ``low-score`` or ``failed``.
4. **Output** (:mod:`.output`): rows of ``poses.csv`` for the bones not failed, then one
   line of ``frames.jsonl``, both flushed and fsynced.

Landmarks are the trial's (``[bones.NAME] landmarks``) or chosen automatically
(:func:`~.landmarks.select_landmarks_for_bones`) in the bone's first good frame, and
written into that frame's record. All state carried from frame to frame (last good poses,
score history, landmarks) is read back from the output on ``resume``; templates are always
re-cut from the stored images at the stored poses. A resumed run therefore computes exactly what an
uninterrupted one does.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.imaging.edges import warp_trapezoid
from fluorotrack.io._files import source_hash
from fluorotrack.io.poses import PoseRow
from fluorotrack.io.run_folder import trial_fingerprint
from fluorotrack.registration.solve import (
    FrameRegistrar,
    FrameResult,
    RegistrationOptions,
    registrar_from_trial,
)
from fluorotrack.tracking.arrangement import centroids_of, check_arrangement, update_pairs
from fluorotrack.tracking.group_motion import GroupSearch, group_frame, plain_guess
from fluorotrack.tracking.hold import hold_collapsed, image_correlation, mark_held
from fluorotrack.tracking.landmarks import select_landmarks_for_bones
from fluorotrack.tracking.motion_search import shifted_guess
from fluorotrack.tracking.options import (
    MAX_SEARCH_SCALE,
    PREDICTORS,
    TrackingOptions,
    frame_order,
    parse_frames,
    registration_table,
)
from fluorotrack.tracking.output import TrackOutput
from fluorotrack.tracking.predict import predict_by_templates
from fluorotrack.tracking.recovery import TrackedFrame, frame_objective, recover_frame
from fluorotrack.tracking.status import (
    FAILED,
    LOW_SCORE,
    OK,
    BoneStatus,
    classify,
    contour_support,
    min_edge_pixels_for,
    pose_jump,
    reference_score,
)
from fluorotrack.tracking.summary import PREDICTOR_LABELS, TrackSummary, summarise

__all__ = ["PREDICTORS", "PREDICTOR_LABELS", "Tracker", "TrackingOptions", "TrackSummary",
           "frame_order", "parse_frames", "registration_table", "track_trial"]


#: Good frames (frame, pose) kept per bone: the predictors use the last two or three, the
#: recovery's neighbour hypothesis a neighbour's pose in a bone's last good frame.
KEEP_GOOD = 2 * MAX_SEARCH_SCALE


@dataclass
class _BoneState:
    good: list[tuple[int, np.ndarray]] = field(default_factory=list)  # last good frames
    history: list[float] = field(default_factory=list)
    support: list[float] = field(default_factory=list)
    landmarks: np.ndarray | None = None
    pairs: dict[str, tuple[int, float]] = field(default_factory=dict)  # arrangement refs

    def add_good(self, frame: int, tf: np.ndarray, score: float,
                 support: float | None = None, *, reference: bool = True) -> None:
        self.good = [*self.good[-(KEEP_GOOD - 1):], (frame, tf)]
        if reference:  # only ``ok`` frames make the reference of the ratio rules
            self.history.append(float(score))
            self.support.append(float("nan") if support is None else float(support))


def _finite_or_none(value: Any) -> float | None:
    return float(value) if value is not None and np.isfinite(value) else None


def _penetration_of(name: str, depths: Mapping[str, float]) -> dict[str, float]:
    """Penetration depths ``"A|B"`` of the registration that involve bone ``name``."""
    out = {}
    for key, depth in depths.items():
        a, _, b = key.partition("|")
        if name in (a, b):
            out[b if a == name else a] = float(depth)
    return out


def _as_pose(tf: Any) -> np.ndarray:
    out = np.array(tf, dtype=np.float64)
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


class Tracker:
    """Tracks the bones of a trial through its frames.

    Parameters
    ----------
    trial : Trial
        A loaded trial (:func:`fluorotrack.io.trial.load_trial`).
    options : TrackingOptions, optional
        Default: the trial's ``[tracking]`` table.
    registration : RegistrationOptions, optional
        Default: the trial's ``[registration]`` table; when it chooses no ``similarity``,
        on top of ``registration.options.RECOMMENDED_SETTINGS`` (pathlength; ``register``
        uses ``drr`` for trials whose bones all have volumes, tracking not yet: the ``drr``
        term has not been measured in tracking).
    registrar : FrameRegistrar, optional
        Use this registrar (its cameras and bones) instead of building one from the trial.
    group_search : GroupSearch, optional
        The large-motion group search (:mod:`.group_motion`; used with ``[tracking] group``).
    """

    def __init__(
        self,
        trial: Any,
        *,
        options: TrackingOptions | None = None,
        registration: RegistrationOptions | None = None,
        registrar: FrameRegistrar | None = None,
        group_search: GroupSearch | None = None,
    ) -> None:
        self.trial, self.group_search = trial, group_search
        if options is None:
            table = (trial.options or {}).get("tracking", {})
            options = TrackingOptions.from_mapping(table, source=f"{trial.path}: [tracking]")
        self.options = options
        if options.group.group and group_search is None:
            raise InputError(f"{trial.path}: [tracking] group = true needs the group search "
                             "(fluorotrack.pipeline.track.track_frames gives it)")
        if registrar is None and registration is None:
            registration = RegistrationOptions.from_mapping(
                registration_table(trial), source=f"{trial.path}: [registration]"
            )
        self.registrar = registrar or registrar_from_trial(trial, registration)
        self.cameras = self.registrar.cameras
        self.bones = self.registrar.bones
        self.template_px = {n: options.template.template_size(c) for n, c in self.cameras.items()}
        self._images: dict[int, dict[str, np.ndarray]] = {}
        #: The lock of a dead run that the last :meth:`run` took over (None: there was none).
        self.stale_lock: dict[str, Any] | None = None

    # -- images --------------------------------------------------------------------------
    def raw_images(self, frame: int) -> dict[str, np.ndarray]:
        """Return the frame's raw image per camera."""
        return {c: self.trial.frames[c].read(frame) for c in self.cameras}

    def corrected(self, frame: int, raw: Mapping[str, np.ndarray] | None = None
                  ) -> dict[str, np.ndarray]:
        """Return the frame's images in the cameras' pixel frame (trapezoid-corrected)."""
        if frame in self._images:
            return self._images[frame]
        raw = raw if raw is not None else self.raw_images(frame)
        out = {}
        for c, img in raw.items():
            settings = self.trial.camera_settings.get(c)
            trapezoid = getattr(settings, "trapezoid", None)
            out[c] = warp_trapezoid(img, trapezoid) if trapezoid is not None else np.asarray(img)
        self._images[frame] = out
        return out

    def _keep_images(self, frames: set[int]) -> None:
        for k in [k for k in self._images if k not in frames]:
            del self._images[k]

    # -- the loop ------------------------------------------------------------------------
    def initial_poses(self, given: Mapping[str, np.ndarray] | None = None
                      ) -> dict[str, np.ndarray]:
        """Return the starting poses: ``given`` where present, else the trial's ``initial_pose``."""
        out = {}
        for name in self.bones:
            if given is not None and name in given:
                out[name] = _as_pose(given[name])
                continue
            spec = self.trial.bones.get(name)
            pose = getattr(spec, "initial_pose", None)
            if pose is None:
                raise InputError(
                    f"{self.trial.path}: bones.{name}.initial_pose is missing; tracking needs a "
                    "starting pose for every bone"
                )
            out[name] = _as_pose(pose)
        return out

    def settings(self, order: Sequence[int], initial: Mapping[str, np.ndarray]) -> dict[str, Any]:
        """Return the run's settings as stored in ``track.json`` (a resume must match them)."""
        return {
            "trial": str(Path(self.trial.path).resolve()),
            "frames": [int(k) for k in order],
            "bones": list(self.bones),
            "cameras": list(self.cameras),
            "tracking": self.options.to_dict(),
            "registration": self.registrar.options.to_dict(),
            "initial": {n: np.asarray(t).tolist() for n, t in initial.items()},
        }

    def run(
        self,
        out_dir: str | Path,
        order: Sequence[int],
        *,
        resume: bool = False,
        overwrite: bool = False,
        initial: Mapping[str, np.ndarray] | None = None,
        on_frame: Callable[[dict[str, Any]], None] | None = None,
    ) -> TrackSummary:
        """Track the frames ``order`` (in that order) into ``out_dir``.

        Parameters
        ----------
        out_dir : path-like
            Output folder (see :mod:`fluorotrack.tracking.output`).
        order : sequence of int
            Frames in tracking order (:func:`frame_order`).
        resume : bool
            Continue the run in ``out_dir`` after its last complete frame.
        overwrite : bool
            Replace a run already in ``out_dir``.
        initial : mapping of str to (4, 4) array, optional
            Starting poses of the first frame (default: the trial's ``initial_pose``).
        on_frame : callable, optional
            Called with each frame's record once it is written (also once per frame that
            a resume finds complete, with ``"resumed": True``).

        Returns
        -------
        TrackSummary
        """
        order = [int(k) for k in order]
        bad = [k for k in order if not 0 <= k < self.trial.n_frames]
        if bad:
            raise InputError(f"frames {bad[:3]}: the trial has frames 0..{self.trial.n_frames - 1}")
        start_poses = self.initial_poses(initial)
        state = {n: _BoneState() for n in self.bones}
        given = {n: np.asarray(s.landmarks, dtype=np.float64).reshape(-1, 3)
                 for n, s in self.trial.bones.items()
                 if n in self.bones and getattr(s, "landmarks", None) is not None}
        for n, lm in given.items():
            state[n].landmarks = lm
        seconds: list[float] = []
        records: list[dict[str, Any]] = []
        settings = self.settings(order, start_poses)
        fingerprint = trial_fingerprint(self.trial, settings,
                                        code=source_hash("fluorotrack.tracking.loop"))
        with TrackOutput(out_dir, settings, resume=resume, overwrite=overwrite,
                         fingerprint=fingerprint) as out:
            self.stale_lock = out.stale_lock
            poses_done = out.state.poses()
            for i, rec in enumerate(out.state.records):
                if rec["frame"] != order[i]:
                    raise InputError(f"{out.frames_path}: frame {rec['frame']} out of order")
                self._replay(state, rec, poses_done)
                records.append(rec)
                if on_frame is not None:
                    on_frame({**rec, "resumed": True})
            resumed = len(records)
            for k in order[resumed:]:
                t0 = time.perf_counter()
                rows, rec = self._track_frame(k, state, start_poses, is_first=not records)
                rec["seconds_total"] = time.perf_counter() - t0
                out.append(rows, rec)
                seconds.append(rec["seconds_total"])
                records.append(rec)
                if on_frame is not None:
                    on_frame(rec)
            summary = self._summary(order, records, resumed, seconds, out_dir)
            out.write_outcome(summary.outcome())
        return summary

    def _replay(self, state: dict[str, _BoneState], rec: dict[str, Any],
                poses: Mapping[tuple[int, str], np.ndarray]) -> None:
        frame = int(rec["frame"])
        for name, lm in (rec.get("landmarks") or {}).items():
            state[name].landmarks = np.asarray(lm, dtype=np.float64).reshape(-1, 3)
        for name, status in rec["status"].items():
            if status != FAILED:
                score = rec["scores"][name]  # frames.jsonl stores NaN as null
                state[name].add_good(frame, poses[(frame, name)],
                                     float("nan") if score is None else score,
                                     (rec.get("support") or {}).get(name),
                                     reference=status == OK)
        ok = {n: poses[(frame, n)] for n, status in rec["status"].items() if status == OK}
        update_pairs({n: st.pairs for n, st in state.items()}, frame,
                     centroids_of(self.bones, ok))

    def _predict(
        self, k: int, name: str, st: _BoneState, start: np.ndarray,
        images_k: Mapping[str, np.ndarray],
    ) -> tuple[np.ndarray, str, dict[str, Any], tuple[np.ndarray, str] | None]:
        if not st.good:
            return start, "initial", {}, None
        f_last, tf_last = st.good[-1]
        centre = self.bones[name].centroid
        guess, fallback = plain_guess(st.good, k, centre)
        if self.options.predictor == "previous":
            return tf_last, "previous", {}, None
        info: dict[str, Any] = {}
        plain = (guess, fallback)  # the template pose is compared with this one
        if self.options.shift.applies(self.options.predictor):  # large motion: whole bone
            guess, fallback = self._shift_guess(k, name, st, guess, fallback, images_k, info)
        if self.options.predictor == "velocity" or st.landmarks is None:
            return guess, fallback, info, None
        pred = predict_by_templates(
            self.cameras, st.landmarks, tf_last, self.corrected(f_last), images_k,
            tf_guess=guess, options=self.options.template,
            search_scale=min(abs(k - f_last), MAX_SEARCH_SCALE),
        )
        info.update({"matched": pred.n_matched, "landmarks": pred.n_landmarks,
                     "from_frame": f_last})
        if pred.tf_world_bone is None:
            info["reason"] = pred.reason
            return guess, fallback, info, None
        info["rms_mm"] = pred.rms_mm
        gap = abs(k - f_last)
        dist, angle = pose_jump(tf_last, pred.tf_world_bone, centre)
        rules = self.options.status
        if dist > rules.max_translation_mm * gap or angle > rules.max_rotation_deg * gap:
            info["reason"] = f"template motion {dist:.1f} mm / {angle:.1f} deg is implausible"
            return guess, fallback, info, None
        return pred.tf_world_bone, "template", info, plain

    def _shift_guess(self, k: int, name: str, st: _BoneState, guess: np.ndarray,
                     fallback: str, images_k: Mapping[str, np.ndarray], info: dict[str, Any]
                     ) -> tuple[np.ndarray, str]:
        """Return the guess moved by the whole-bone search, or as it is (:func:`shifted_guess`)."""
        return shifted_guess(self.cameras, self.bones[name], st.good, k, (guess, fallback),
                             self.corrected(st.good[-1][0]), images_k, self.options, info)

    def _register_best(self, prepared: Any, k: int, predicted: dict[str, np.ndarray],
                       predictor: dict[str, str], info: dict[str, dict[str, Any]],
                       alternative: Mapping[str, tuple[np.ndarray, str]]) -> FrameResult:
        """Register from the template and from the fall-back predictions; keep the better.

        Both results are scored by Eq. (2) with one similarity term (ROIs fixed by the
        fall-back guesses) and their own penetration depths (beyond the registration's
        ``penalty_tolerance_mm``, as its penalty); the template start is kept
        only when it reaches a strictly higher objective, so the predictor is never worse
        than its fall-back by the registration's own criterion.
        """
        names = list(self.bones)
        fallback = {n: alternative[n][0] if n in alternative else predicted[n] for n in names}
        res_t = self.registrar.register(prepared, predicted, frame=k)
        res_f = self.registrar.register(prepared, fallback, frame=k)
        obj_t = frame_objective(self.registrar, prepared, fallback, res_t)
        obj_f = frame_objective(self.registrar, prepared, fallback, res_f)
        for name in alternative:
            info[name]["objective_template"] = obj_t
            info[name]["objective_" + alternative[name][1]] = obj_f
        if np.isfinite(obj_t) and obj_t > obj_f:
            return res_t
        for name in alternative:
            predicted[name], predictor[name] = alternative[name]
            info[name]["reason"] = (f"registration from the {alternative[name][1]} guess "
                                    "reaches an objective at least as high")
        return res_f

    def _track_frame(self, k: int, state: dict[str, _BoneState],
                     start: Mapping[str, np.ndarray], *, is_first: bool
                     ) -> tuple[list[PoseRow], dict[str, Any]]:
        raw = self.raw_images(k)
        images_k = self.corrected(k, raw)
        prepared = self.registrar.prepare(raw, frame=k)
        edge_pixels = {c: int(np.count_nonzero(e)) for c, e in prepared.edges.items()}
        grouped = group_frame(self.registrar, self.group_search, self.options.group, k,
                              {n: st.good for n, st in state.items()}, start, raw, prepared,
                              {n: st.pairs for n, st in state.items()})
        if grouped is not None:  # large motion: the bones searched together
            predicted, predictor, pred_info, result = grouped
        else:
            predicted, predictor, pred_info, alternative = {}, {}, {}, {}
            for name, st in state.items():
                predicted[name], predictor[name], pred_info[name], alt = self._predict(
                    k, name, st, start[name], images_k)
                if alt is not None:
                    alternative[name] = alt
            result = (self._register_best(prepared, k, predicted, predictor, pred_info,
                                          alternative)
                      if alternative else self.registrar.register(prepared, predicted, frame=k))
        frame = TrackedFrame(k, prepared, edge_pixels, predicted, predictor, result)
        verdicts = self.classify_frame(frame, state)
        recovery: dict[str, dict[str, Any]] = {}
        held: dict[str, str] = {}
        before_hold = {n: v[0].status for n, v in verdicts.items()}
        returning = [n for n, st in state.items() if st.good and abs(k - st.good[-1][0]) > 1]
        edges = self._has_edges(frame)
        if self.options.hold and edges:  # returning bones: recovery first, then held
            verdicts = self._hold(frame, state, verdicts, held, returning)
        if self.options.recovery != "off" and edges:  # held bones stay fixed
            verdicts = recover_frame(
                self.registrar, frame, {n: st.good for n, st in state.items()}, verdicts,
                recovery, classify_frame=lambda f: mark_held(self.classify_frame(f, state), held),
                statuses=(FAILED,) if self.options.recovery == "failed" else (FAILED, LOW_SCORE),
                returning=returning, held=tuple(held))
        if self.options.hold and edges and returning:
            verdicts = self._hold(frame, state, verdicts, held, ())
        rows = [PoseRow(k, name, tf, {"score": score, "status": verdict.status,
                                      "predictor": frame.predictor[name]})
                for name, (verdict, tf, score) in verdicts.items() if verdict.status != FAILED]
        rec = self._record(frame, verdicts, pred_info, recovery)
        if held:
            rec["hold"] = {"held": held, "first_status": before_hold}
        # Landmarks are chosen in a bone's first good frame, at the registered poses.
        good_now = {r.bone: r.tf_world_bone for r in rows}
        pick = [n for n, st in state.items() if st.landmarks is None and n in good_now]
        if pick and self.options.predictor == "template":
            chosen = select_landmarks_for_bones(
                self.bones, good_now, self.cameras, images_k, self.template_px, names=pick,
                n_landmarks=self.options.n_landmarks,
            )
            rec["landmarks"] = {n: lm.tolist() for n, lm in chosen.items()}
        if is_first:
            rec["first"] = True
        self._replay(state, rec, {(k, r.bone): r.tf_world_bone for r in rows})
        keep = {st.good[-1][0] for st in state.values() if st.good} | {k}
        self._keep_images(keep)
        return rows, rec

    def _hold(self, frame: TrackedFrame, state: dict[str, _BoneState], verdicts: Any,
              held: dict[str, str], exclude: Sequence[str]) -> Any:
        """Hold collapsed bones at their predictions (:func:`~.hold.hold_collapsed`)."""
        n_ref = self.options.status.reference_frames

        def appearance(name: str) -> float:
            if not state[name].good:
                return float("nan")
            f_last, tf_last = state[name].good[-1]
            return image_correlation(self.bones[name], self.cameras, (
                self.corrected(f_last), tf_last), (self.corrected(frame.k), frame.predicted[name]))

        return hold_collapsed(
            self.registrar, frame, verdicts,
            {n: reference_score(st.history, n_ref) for n, st in state.items()}, held,
            classify_frame=lambda f: self.classify_frame(f, state),
            fail_ratio=self.options.status.fail_ratio, appearance=appearance,
            max_correlation=self.options.hold_max_correlation, exclude=exclude)

    def _record(self, frame: TrackedFrame, verdicts: Mapping[str, tuple[BoneStatus, Any, float]],
                pred_info: Mapping[str, dict[str, Any]],
                recovery: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
        """Return the frame's ``frames.jsonl`` record (without landmarks and ``first``)."""
        result = frame.result
        rec: dict[str, Any] = {
            "frame": int(frame.k),
            "status": {n: v[0].status for n, v in verdicts.items()},
            "scores": {n: _finite_or_none(result.scores.get(n)) for n in verdicts},
            "predictor": dict(frame.predictor),
            "prediction": {n: v for n, v in pred_info.items() if v},
            "reason": {n: v[0].reason for n, v in verdicts.items() if v[0].reason},
            "support": {n: _finite_or_none(v) for n, v in frame.support.items()},
            "edge_pixels": frame.edge_pixels,
            "registration": {key: v for key, v in result.to_json().items()
                             if key not in ("frame", "poses", "scores", "status")},
        }
        if recovery:
            rec["recovery"] = dict(recovery)
        return rec

    def _has_edges(self, frame: TrackedFrame) -> bool:
        """Whether every view of the frame passes status rule 1 (edges to register on)."""
        least = self.options.status.min_edge_pixels
        return all(count >= min_edge_pixels_for(least, frame.prepared.edges[c].shape[1])
                   for c, count in frame.edge_pixels.items())

    def classify_frame(self, frame: TrackedFrame, state: Mapping[str, _BoneState]
                        ) -> dict[str, tuple[BoneStatus, np.ndarray | None, float]]:
        """Apply the status rules to every bone of a registered frame.

        Returns ``{bone: (status, pose or None, score)}``; fills ``frame.support``.
        """
        result, prepared = frame.result, frame.prepared
        frame.support = {}
        out = {}
        for name, st in state.items():
            tf = _as_pose(result.poses[name]) if name in result.poses else None
            score = _finite_or_none(result.scores.get(name))
            score = float("nan") if score is None else score
            if tf is not None and np.all(np.isfinite(tf)):
                frame.support[name] = float(np.mean([
                    contour_support(self.bones[name], tf, cam, prepared.edges[c],
                                    tolerance_px=self.options.status.support_px)
                    for c, cam in self.cameras.items()]))
            verdict = classify(
                score, tf, centre_model=self.bones[name].centroid, history=st.history,
                last_good=(st.good[-1][1], st.good[-1][0]) if st.good else None,
                frame=frame.k, edge_pixels=list(frame.edge_pixels.values()),
                rules=self.options.status,
                image_widths=[prepared.edges[c].shape[1] for c in frame.edge_pixels],
                predicted=(frame.predicted[name] if frame.predictor[name] != "initial"
                           else None),
                support=frame.support.get(name), support_history=st.support,
                penetration=_penetration_of(name, result.penetration),
            )
            flags = result.problems.get(name)  # geometry sanity (registration.sanity)
            if flags and verdict.status != FAILED:
                verdict = BoneStatus(FAILED if name in result.unmeasurable else LOW_SCORE,
                                     "; ".join(flags))
            out[name] = (verdict, tf, score)
        return check_arrangement(out, self.bones, {n: st.pairs for n, st in state.items()},
                                 self.options.status.max_arrangement_mm)

    def _summary(self, order: Sequence[int], records: Sequence[dict[str, Any]], resumed: int,
                 seconds: Sequence[float], out_dir: str | Path) -> TrackSummary:
        return summarise(list(self.bones), len(order), records, resumed, seconds, str(out_dir))


def track_trial(
    trial: Any,
    out_dir: str | Path,
    *,
    frames: tuple[int, int] | None = None,
    reverse: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    options: TrackingOptions | None = None,
    registration: RegistrationOptions | None = None,
    initial: Mapping[str, np.ndarray] | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
) -> TrackSummary:
    """Track a trial's bones through ``frames`` into ``out_dir`` (see :class:`Tracker`).

    Parameters
    ----------
    trial : Trial
        A loaded trial.
    out_dir : path-like
        Output folder.
    frames : (start, stop), optional
        Frame range, ``stop`` excluded (default: all).
    reverse : bool
        Track backwards, from ``stop - 1`` down to ``start``.
    resume, overwrite : bool
        See :meth:`Tracker.run`.
    options : TrackingOptions, optional
        Default: the trial's ``[tracking]`` table.
    registration : RegistrationOptions, optional
        Default: the trial's ``[registration]`` table.
    initial : mapping of str to (4, 4) array, optional
        Starting poses of the first tracked frame (default: the trial's ``initial_pose``).
    on_frame : callable, optional
        Called with each frame's record.

    Returns
    -------
    TrackSummary
    """
    start, stop = frames if frames is not None else (0, trial.n_frames)
    tracker = Tracker(trial, options=options, registration=registration)
    return tracker.run(out_dir, frame_order(start, stop, reverse=reverse), resume=resume,
                       overwrite=overwrite, initial=initial, on_frame=on_frame)
