"""The state of one viewed trial: poses, contours, nudges, background runs, picks, series.

A :class:`ViewerSession` holds the trial, its bone models, the editable result
(:class:`~.result.EditableResult`), the frame cache (:class:`~.frames.FrameCache`), the
background runner (:class:`~.jobs.JobRunner`) and the landmark picks. The server
(:mod:`.server`) only checks requests and calls it.

Poses shown and edited in frame ``k`` are the result's rows. A bone without a row in
``k`` is drawn (dashed, on the page) at its nearest row in another frame, else at the
trial's ``initial_pose``; nudging or registering it writes a row for ``k``.

A nudge moves a bone in its own anatomical frame (``tf_model_anat``, origin at the
centroid): ``tf_world_bone' = tf_world_bone @ tf_model_anat @ D @ inv(tf_model_anat)``
with ``D`` a translation along, or a rotation about, one anatomical axis.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.geometry.transforms import (
    compose,
    invert_transform,
    make_transform,
    rotation_from_rotvec,
)
from fluorotrack.imaging.edges import PAPER_MIN_CONTOUR_PX, scaled_length, warp_trapezoid
from fluorotrack.io.picks import Pick, read_picks_csv, write_picks_csv
from fluorotrack.io.poses import PoseRow
from fluorotrack.io.run_folder import OutputLock, prepare_output_folder
from fluorotrack.io.trial import load_trial
from fluorotrack.registration.contours import occluding_contour_segments
from fluorotrack.report.kinematics import relative_kinematics
from fluorotrack.report.overlays import bone_region_window
from fluorotrack.report.plots import bone_colour
from fluorotrack.viewer.compute import Computations
from fluorotrack.viewer.frames import FrameCache
from fluorotrack.viewer.jobs import JobContext, JobRunner
from fluorotrack.viewer.result import CORRECTED, EditableResult

#: Nudge axes: translations along (mm) and rotations about (deg) the anatomical axes.
NUDGE_AXES = ("tx", "ty", "tz", "rx", "ry", "rz")

#: Largest single nudge accepted (mm or deg).
MAX_NUDGE = 50.0

#: Folder of the result when ``fluorotrack view`` is given none (inside the trial folder).
DEFAULT_RESULT = "viewer-result"


def nudge_pose(tf_world_bone: np.ndarray, tf_model_anat: np.ndarray, axis: str,
               amount: float) -> np.ndarray:
    """Move a pose along or about one axis of the bone's anatomical frame.

    Parameters
    ----------
    tf_world_bone : (4, 4) array
        Current pose.
    tf_model_anat : (4, 4) array
        The bone's anatomical frame in model coordinates.
    axis : {"tx", "ty", "tz", "rx", "ry", "rz"}
        Translation along, or rotation about, the anatomical x, y or z axis.
    amount : float
        mm for translations, degrees for rotations.

    Returns
    -------
    (4, 4) array
        The new ``tf_world_bone``.
    """
    index = "xyz".index(axis[1])
    delta = np.eye(4)
    if axis[0] == "t":
        delta[index, 3] = float(amount)
    else:
        rotvec = np.zeros(3)
        rotvec[index] = np.deg2rad(float(amount))
        delta = make_transform(rotation_from_rotvec(rotvec), np.zeros(3))
    out = compose(tf_world_bone, tf_model_anat, delta, invert_transform(tf_model_anat))
    out[3] = [0.0, 0.0, 0.0, 1.0]
    return out


def shown_to_raw(trapezoid: np.ndarray | None, uv: Any) -> np.ndarray:
    """Map a pixel of the trapezoid-corrected view back to the frame as read."""
    uv = np.asarray(uv, dtype=np.float64)
    if trapezoid is None:
        return uv.copy()
    p = np.linalg.solve(np.asarray(trapezoid, dtype=np.float64), np.array([uv[0], uv[1], 1.0]))
    return p[:2] / p[2]


def raw_to_shown(trapezoid: np.ndarray | None, uv: Any) -> np.ndarray:
    """Map a pixel of the frame as read into the trapezoid-corrected view."""
    uv = np.asarray(uv, dtype=np.float64)
    if trapezoid is None:
        return uv.copy()
    p = np.asarray(trapezoid, dtype=np.float64) @ np.array([uv[0], uv[1], 1.0])
    return p[:2] / p[2]


def _flat(segments: np.ndarray) -> list[float]:
    """(K, 2, 2) segments as a flat list u0, v0, u1, v1, ... rounded to 1/100 px."""
    return np.round(np.asarray(segments, dtype=np.float64).reshape(-1), 2).tolist()


class ViewerSession:
    """One trial and its result, as the viewer shows and edits them.

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its trial.toml.
    result_dir : path-like, optional
        Result folder (``poses.csv``); default ``TRIAL/viewer-result``. It is locked
        (:class:`fluorotrack.io.run_folder.OutputLock`, command ``view``) until
        :meth:`close`, so that no ``register`` / ``track`` run writes it meanwhile.
    picks_path : path-like, optional
        Where landmark picks are written; default ``RESULT/picks.csv``.
    prefetch : int, optional
        Frames the frame cache encodes ahead in the background.
    """

    def __init__(self, trial_path: str | os.PathLike[str],
                 result_dir: str | os.PathLike[str] | None = None, *,
                 picks_path: str | os.PathLike[str] | None = None, prefetch: int = 4) -> None:
        self.trial = load_trial(trial_path)
        self.bones = self.trial.load_bones()
        self.colours = {name: bone_colour(i) for i, name in enumerate(self.bones)}
        folder = Path(result_dir) if result_dir is not None else self.trial.root / DEFAULT_RESULT
        prepare_output_folder(folder)
        self.result = EditableResult(folder, list(self.bones))
        self.frames = FrameCache(self.trial, prefetch=prefetch, windows=self._windows())
        self.compute = Computations(self.trial)
        self.jobs = JobRunner()
        self.picks_path = Path(picks_path) if picks_path is not None else folder / "picks.csv"
        self.picks: list[Pick] = (read_picks_csv(self.picks_path) if self.picks_path.is_file()
                                  else [])
        self._lock = threading.RLock()
        width = max(c.width for c in self.trial.cameras.values())
        self.min_contour_px = scaled_length(PAPER_MIN_CONTOUR_PX, width)
        # the viewer writes the result: no register/track run may write it meanwhile
        self._lock_file = OutputLock(folder, "view").acquire()

    def _windows(self) -> dict[str, tuple[float, float] | None]:
        """Grey-level window per camera: the bones' region in the first frame."""
        if self.trial.n_frames == 0:
            return {}
        points = []
        for name, model in self.bones.items():
            tf, _ = self.pose_for_edit(0, name)
            if tf is not None:
                points.append(model.vertices[::10] @ tf[:3, :3].T + tf[:3, 3])
        out: dict[str, tuple[float, float] | None] = {}
        raw = self.trial.read_frame(0)
        for cam_name, camera in self.trial.cameras.items():
            trapezoid = getattr(self.trial.camera_settings.get(cam_name), "trapezoid", None)
            frame = raw[cam_name] if trapezoid is None else warp_trapezoid(raw[cam_name],
                                                                           trapezoid)
            uv = camera.project(np.concatenate(points)) if points else None
            out[cam_name] = bone_region_window(frame, uv)
        return out

    @property
    def folders(self) -> list[Path]:
        """The folders the server may read from: the trial's and the result's."""
        return [self.trial.root.resolve(), self.result.folder.resolve()]

    def close(self) -> None:
        """Stop background threads and release the result folder's lock."""
        self.jobs.close()
        self.frames.close()
        self._lock_file.release()

    # -- description -----------------------------------------------------------------------
    def meta(self) -> dict[str, Any]:
        """Return what the page needs once: cameras, bones, frames, files."""
        return {
            "trial": self.trial.name,
            "trial_path": str(self.trial.path),
            "result": str(self.result.path),
            "replaced": str(self.result.replaced_path),
            "picks": str(self.picks_path),
            "n_frames": int(self.trial.n_frames),
            "frame_rate": self.trial.frame_rate,
            "cameras": [{"name": n, "width": int(c.width), "height": int(c.height)}
                        for n, c in self.trial.cameras.items()],
            "bones": [{"name": n, "colour": self.colours[n],
                       "landmarks": self.landmark_candidates(n)} for n in self.bones],
            "nudge_axes": list(NUDGE_AXES),
        }

    # -- poses and contours ----------------------------------------------------------------
    def pose_for_edit(self, frame: int, bone: str) -> tuple[np.ndarray | None, str]:
        """Return the pose a bone is drawn and edited at in ``frame``, and its source.

        Returns
        -------
        (pose or None, source)
            ``source`` is ``"result"``, ``"frame N"`` (nearest row elsewhere) or
            ``"initial"``; ``(None, "none")`` when nothing gives a pose.
        """
        tf = self.result.pose(frame, bone)
        if tf is not None:
            return tf, "result"
        near = self.result.nearest_pose(frame, bone)
        if near is not None:
            return near[1], f"frame {near[0]}"
        initial = self.trial.bones[bone].initial_pose
        if initial is not None:
            return np.asarray(initial, dtype=np.float64), "initial"
        return None, "none"

    def contours(self, poses: Mapping[str, np.ndarray]) -> dict[str, dict[str, list[float]]]:
        """Projected occluding contours ``{camera: {bone: [u0, v0, u1, v1, ...]}}``."""
        out: dict[str, dict[str, list[float]]] = {}
        for cam_name, camera in self.trial.cameras.items():
            per = {}
            for bone, tf in poses.items():
                segments = occluding_contour_segments(self.bones[bone], tf, camera,
                                                      min_length=self.min_contour_px)
                per[bone] = _flat(segments)
            out[cam_name] = per
        return out

    def frame_state(self, frame: int, *, contours: bool = True) -> dict[str, Any]:
        """Return poses, statuses, scores and (optionally) contours of every bone in a frame.

        Parameters
        ----------
        frame : int
            Frame index.
        contours : bool
            Include ``contours`` (:meth:`contours`); the page asks for them in binary
            (:meth:`contour_bytes`) instead.
        """
        with self._lock:
            bones: dict[str, Any] = {}
            poses: dict[str, np.ndarray] = {}
            for name in self.bones:
                tf, source = self.pose_for_edit(frame, name)
                bones[name] = {
                    "source": source,
                    "status": self.result.status(frame, name),
                    "score": self.result.score(frame, name),
                    "pose": None if tf is None else tf.tolist(),
                }
                if tf is not None:
                    poses[name] = tf
            state: dict[str, Any] = {"frame": int(frame), "bones": bones}
            if contours:
                state["contours"] = self.contours(poses)
            return state

    def contour_bytes(self, frame: int) -> bytes:
        """Return the frame's contours packed for the page (little-endian).

        For each camera, then each bone, in trial order: a ``uint32`` count ``n`` of values,
        then ``n`` ``float32`` values ``u0, v0, u1, v1, ...`` (4 per segment, pixels);
        ``n = 0`` for a bone without a pose.
        """
        with self._lock:
            poses = {}
            for name in self.bones:
                tf, _ = self.pose_for_edit(frame, name)
                if tf is not None:
                    poses[name] = tf
            parts = []
            for camera in self.trial.cameras.values():
                for name, model in self.bones.items():
                    if name in poses:
                        seg = occluding_contour_segments(model, poses[name], camera,
                                                         min_length=self.min_contour_px)
                        values = np.asarray(seg, dtype="<f4").reshape(-1)
                    else:
                        values = np.zeros(0, dtype="<f4")
                    parts.append(np.array([values.size], dtype="<u4").tobytes())
                    parts.append(values.tobytes())
            return b"".join(parts)

    def nudge(self, frame: int, bone: str, axis: str, amount: float, *,
              contours: bool = True) -> dict[str, Any]:
        """Nudge a bone in ``frame`` and write it to the result (status ``corrected``).

        Parameters
        ----------
        frame : int
            Frame index.
        bone : str
            Bone name.
        axis : str
            One of :data:`NUDGE_AXES`.
        amount : float
            mm or degrees.
        contours : bool
            Include the contours in the returned state.

        Returns
        -------
        dict
            The frame's new :meth:`frame_state`.
        """
        with self._lock:
            tf, source = self.pose_for_edit(frame, bone)
            if tf is None:
                raise LookupError(f"bone {bone} has no pose in any frame and no initial_pose")
            new = nudge_pose(tf, self.bones[bone].tf_model_anat, axis, amount)
            self.result.replace([PoseRow(frame, bone, new, {"score": float("nan"),
                                                            "status": CORRECTED})], "nudge")
            return self.frame_state(frame, contours=contours)

    def _start_poses(self, frame: int) -> dict[str, np.ndarray]:
        poses = {}
        for name in self.bones:
            tf, _ = self.pose_for_edit(frame, name)
            if tf is None:
                raise LookupError(f"bone {name} has no pose to start from in frame {frame}")
            poses[name] = tf
        return poses

    # -- background runs -------------------------------------------------------------------
    def register_from_here(self, frame: int) -> int:
        """Queue the registration of ``frame`` from its current poses; return the job id."""
        initial = self._start_poses(frame)

        def run(ctx: JobContext) -> dict[str, Any]:
            ctx.report(0.05, "preparing the registration")
            rows = self.compute.register(frame, initial)
            ctx.check()
            with self._lock:
                self.result.replace(rows, "register")
            return {"frame": frame, "status": {r.bone: r.extra["status"] for r in rows},
                    "score": {r.bone: r.extra["score"] for r in rows}}

        return self.jobs.submit("register", f"register frame {frame}", run).id

    def track_from_here(self, frame: int, *, reverse: bool = False,
                        stop: int | None = None) -> int:
        """Queue tracking from ``frame`` forwards (or backwards); return the job id."""
        initial = self._start_poses(frame)
        last = (0 if stop is None else stop) if reverse else (
            self.trial.n_frames - 1 if stop is None else stop)
        total = abs(last - frame) + 1
        run_dir = self.result.folder / ".viewer-runs" / (
            f"track-{frame}-{'backward' if reverse else 'forward'}")

        def run(ctx: JobContext) -> dict[str, Any]:
            done: list[int] = []

            def on_rows(k: int, rows: list[PoseRow], rec: dict[str, Any]) -> None:
                with self._lock:
                    if rows:
                        self.result.replace(rows, "track")
                done.append(k)
                ctx.report(len(done) / total, f"frame {k} ({len(done)}/{total})")
                ctx.check()

            ctx.report(0.0, "preparing the tracker")
            summary = self.compute.track(frame, initial, run_dir, reverse=reverse,
                                         stop=stop, on_rows=on_rows)
            return {"frames": done, "summary": summary}

        word = "backward" if reverse else "forward"
        return self.jobs.submit("track", f"track {word} from frame {frame}", run).id

    # -- series for the plots --------------------------------------------------------------
    def series(self) -> dict[str, Any]:
        """Scores per bone and joint angles of consecutive bones, per frame, and flags."""
        n = self.trial.n_frames
        with self._lock:
            scores = {b: [self.result.score(k, b) for k in range(n)] for b in self.bones}
            status = {b: [self.result.status(k, b) for k in range(n)] for b in self.bones}
            flagged = self.result.flagged(n)
            joints = []
            names = list(self.bones)
            for ref, moving in zip(names[:-1], names[1:], strict=True):
                pm = {k: r.tf_world_bone for (k, b), r in self.result.rows.items() if b == moving}
                pr = {k: r.tf_world_bone for (k, b), r in self.result.rows.items() if b == ref}
                if not set(pm) & set(pr):
                    continue
                kin = relative_kinematics(
                    pm, pr, self.bones[moving].tf_model_anat, self.bones[ref].tf_model_anat,
                    name=f"{moving}-{ref}", moving=moving, reference=ref,
                )
                angles: list[list[float | None]] = [[None, None, None] for _ in range(n)]
                for k, a in zip(kin.frames, kin.angles_deg, strict=True):
                    angles[int(k)] = [round(float(x), 4) for x in a]
                joints.append({"name": f"{moving} rel. {ref}", "moving": moving,
                               "reference": ref, "angles_deg": angles})
        return {"n_frames": n, "scores": scores, "status": status, "flagged": flagged,
                "joints": joints, "angle_names": ["theta (x)", "phi (y)", "psi (z)"]}

    # -- landmark picks --------------------------------------------------------------------
    def landmark_candidates(self, bone: str) -> dict[str, list[float]]:
        """Model landmarks a user can pick for a bone (model mm).

        The trial's ``landmarks`` of the bone (``lm1``, ``lm2``, ...), the named landmarks
        of its frame file, and the six extreme points of the mesh along its anatomical
        axes (``+x``, ``-x``, ... : the vertex farthest along each direction), which are
        recognisable in radiographs.
        """
        model = self.bones[bone]
        out: dict[str, list[float]] = {}
        given = self.trial.bones[bone].landmarks
        if given is not None:
            for i, p in enumerate(np.asarray(given).reshape(-1, 3), start=1):
                out[f"lm{i}"] = [float(x) for x in p]
        named = model.extra.get("anatomical_landmarks")
        if isinstance(named, Mapping):
            for name, p in named.items():
                out[str(name)] = [float(x) for x in p]
        rot, origin = model.tf_model_anat[:3, :3], model.tf_model_anat[:3, 3]
        local = (model.vertices - origin) @ rot
        for i, axis in enumerate("xyz"):
            for sign, label in ((1, "+"), (-1, "-")):
                v = model.vertices[int(np.argmax(sign * local[:, i]))]
                out[f"{label}{axis}"] = [round(float(x), 4) for x in v]
        return out

    def _trapezoid(self, camera: str) -> np.ndarray | None:
        return getattr(self.trial.camera_settings.get(camera), "trapezoid", None)

    def add_pick(self, frame: int, bone: str, landmark: str, camera: str,
                 u: float, v: float) -> list[dict[str, Any]]:
        """Record (or move) a landmark's pixel in one view; write the picks CSV.

        ``u, v`` are pixels of the view as shown (trapezoid-corrected when the camera has a
        correction); the file holds pixels of the frame as read (``io.picks``).
        """
        xyz = self.landmark_candidates(bone).get(landmark)
        if xyz is None:
            raise LookupError(f"bone {bone} has no landmark {landmark!r}")
        raw = shown_to_raw(self._trapezoid(camera), (u, v))
        with self._lock:
            self.picks = [p for p in self.picks
                          if (p.frame, p.bone, p.landmark, p.camera)
                          != (frame, bone, landmark, camera)]
            self.picks.append(Pick(frame, bone, landmark, np.array(xyz, dtype=np.float64),
                                   camera, raw))
            write_picks_csv(self.picks_path, self.picks)
            return self.picks_json()

    def remove_pick(self, frame: int, bone: str, landmark: str, camera: str
                    ) -> list[dict[str, Any]]:
        """Forget a landmark's pixel in one view; write the picks CSV."""
        with self._lock:
            self.picks = [p for p in self.picks
                          if (p.frame, p.bone, p.landmark, p.camera)
                          != (frame, bone, landmark, camera)]
            write_picks_csv(self.picks_path, self.picks)
            return self.picks_json()

    def picks_json(self) -> list[dict[str, Any]]:
        """Return the picks as plain JSON rows (``u, v`` as shown, ``raw_uv`` as stored)."""
        out = []
        for p in self.picks:
            shown = raw_to_shown(self._trapezoid(p.camera), p.uv)
            out.append({"frame": p.frame, "bone": p.bone, "landmark": p.landmark,
                        "model_mm": [float(x) for x in p.model_point], "camera": p.camera,
                        "u": float(shown[0]), "v": float(shown[1]),
                        "raw_uv": [float(x) for x in p.uv]})
        return out

    def projected_landmarks(self, frame: int, bone: str) -> dict[str, dict[str, list[float]]]:
        """Where each landmark candidate projects at the bone's current pose, per camera."""
        tf, _ = self.pose_for_edit(frame, bone)
        if tf is None:
            return {}
        names = list(self.landmark_candidates(bone).items())
        pts = np.array([p for _, p in names], dtype=np.float64)
        world = pts @ tf[:3, :3].T + tf[:3, 3]
        out = {}
        for cam_name, camera in self.trial.cameras.items():
            uv = camera.project(world)
            out[cam_name] = {n: [round(float(a), 2), round(float(b), 2)]
                             for (n, _), (a, b) in zip(names, uv, strict=True)}
        return out
