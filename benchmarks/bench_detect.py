"""Failure detection benchmark: the tracking status rules on planted failures and clean frames.

On a simulated trial with known poses, every frame after the first ``--reference`` frames is
judged by the tracker's own status pass (:func:`fluorotrack.tracking.detection.planted_statuses`:
the rules of ``tracking.status`` on given poses and images, without optimising), once per
condition:

- ``clean``: every bone at its true pose plus a small error (``--noise`` mm and deg per
  axis, seeded: the tracking accuracy the issue asks for), the frame as it is. Any flag is
  a false alarm.
- ``displaced_3mm`` / ``rotated_5deg``: one bone (in turn, frame by frame) moved 3 mm in a
  random direction / turned 5 deg about a random axis through its centroid.
- ``blank``: both views replaced by a uniform image (the median grey of each view).
- ``occluded_one_view`` / ``occluded_both_views``: one bone's projected silhouette
  (dilated by ``--occluder-px``), its bounding box filled with the view's darkest grey (an
  opaque object in the beam), in view 1 or in both.
- ``out_of_view``: one bone moved along view 1's image u axis until its centroid projects
  just outside that view.
- ``returned_40mm``: one bone back after ``RETURN_GAP`` missing frames (its last good frames
  are those before the gap, so the pose-jump rule allows 25 mm per frame of it), 40 mm
  away in a random direction (a wrong place after an occlusion: what the arrangement rule
  is for).

The reference scores and contour supports (ratio rules) are those of the first frames'
``clean`` poses; the two earlier good frames (prediction, jump and correction rules) are the
``clean`` poses of the two frames before. Detection rate: the planted bone-frames flagged
(``failed`` or ``low-score``); false alarms: clean bone-frames flagged, and the bones beside
a planted failure that are flagged.

``--track-planted N`` also tracks (recovery on, default options) the first ``N`` frames of a
copy of the trial with blank frames (``--blank``) and one bone (``--occluded``) hidden in both
views over ``--occluded-frames`` (its true silhouette box filled with the darkest grey), and
reports the frames flagged, recovered and failed per bone, planted failures not flagged,
failures beyond the planted ones, and each bone-frame's worst-axis error.

Trials are simulated once into ``cache_dir()/bench-track/``. ``--smoke``: spine4-fast at
binning 16 over 2 frames, bench_track's smoke trial (its figures mean nothing).

Run: ``python benchmarks/bench_detect.py [--smoke] [--preset P] [--binning N] [--judge N]``
(table on stderr, JSON on stdout) or ``python -m benchmarks detect``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

CONDITIONS = ("clean", "displaced_3mm", "rotated_5deg", "blank", "occluded_one_view",
              "occluded_both_views", "out_of_view", "returned_40mm")

#: Frames a bone of ``returned_40mm`` was missing before the judged frame.
RETURN_GAP = 6


def _trial(preset: str, binning: int, frames: int | None, seed: int) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.bench_track import _trial as simulated

    return simulated(preset, binning, frames, seed, None)


def _turn(tf: np.ndarray, centre_model: np.ndarray, translation: np.ndarray,
          rotvec: np.ndarray) -> np.ndarray:
    from fluorotrack.geometry.transforms import apply_transform, params_to_transform

    centre = apply_transform(tf, centre_model)
    return params_to_transform(np.concatenate([translation, rotvec]), centre) @ tf


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


#: Shapes of the planted occluder (``--occluder-shape``): the bone's dilated silhouette's
#: bounding box (it also hides parts of the neighbours), or the dilated silhouette itself
#: (one bone hidden, the neighbours' outlines beside it left as they are).
OCCLUDER_SHAPES = ("box", "silhouette")


def _occlude(raw: dict, tracker, name: str, tf: np.ndarray, cams: list[str], pad: int,
             shape: str = "box") -> dict:
    import cv2

    from fluorotrack.tracking.landmarks import silhouette_mask

    if shape not in OCCLUDER_SHAPES:
        raise ValueError(f"occluder shape {shape!r}: expected one of {OCCLUDER_SHAPES}")
    out = dict(raw)
    for c in cams:
        mask = silhouette_mask(tracker.bones[name], tf, tracker.cameras[c])
        vv, uu = np.nonzero(mask)
        img = np.array(raw[c], copy=True)
        if vv.size and shape == "silhouette":
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
            img[cv2.dilate(mask.astype(np.uint8), disc) > 0] = img.min()
        elif vv.size:
            v0, v1 = max(0, vv.min() - pad), min(img.shape[0], vv.max() + pad + 1)
            u0, u1 = max(0, uu.min() - pad), min(img.shape[1], uu.max() + pad + 1)
            img[v0:v1, u0:u1] = img.min()
        out[c] = img
    return out


def _out_of_view(tracker, name: str, tf: np.ndarray) -> np.ndarray:
    from fluorotrack.geometry.transforms import apply_transform

    cam = next(iter(tracker.cameras.values()))
    centre = tracker.bones[name].centroid
    c0 = apply_transform(tf, centre)
    # the world direction that moves the centroid along the view's +u axis
    eps = np.eye(3) * 1.0
    du = np.array([cam.project((c0 + e)[None])[0, 0] - cam.project(c0[None])[0, 0]
                   for e in eps])
    direction = du / np.linalg.norm(du)
    for step in range(1, 400):
        moved = tf.copy()
        moved[:3, 3] += direction * step * 5.0
        u, v = cam.project(apply_transform(moved, centre)[None])[0]
        if not (0 <= u < cam.width and 0 <= v < cam.height):
            return moved
    return moved


def _planted(cond: str, k: int, names: list[str], clean: dict, raw: dict, tracker,
             rng: np.random.Generator, pad: int) -> tuple[dict, dict, list[str]]:
    """Return (poses, images, planted bones) of one condition in frame ``k``."""
    name = names[k % len(names)]
    poses = dict(clean)
    centre = tracker.bones[name].centroid
    if cond == "clean":
        return poses, raw, []
    if cond == "displaced_3mm":
        poses[name] = _turn(clean[name], centre, 3.0 * _unit(rng), np.zeros(3))
    elif cond == "rotated_5deg":
        poses[name] = _turn(clean[name], centre, np.zeros(3), np.radians(5.0) * _unit(rng))
    elif cond == "blank":
        return poses, {c: np.full_like(img, np.median(img)) for c, img in raw.items()}, names
    elif cond == "occluded_one_view":
        return poses, _occlude(raw, tracker, name, clean[name], list(raw)[:1], pad), [name]
    elif cond == "occluded_both_views":
        return poses, _occlude(raw, tracker, name, clean[name], list(raw), pad), [name]
    elif cond == "out_of_view":
        poses[name] = _out_of_view(tracker, name, clean[name])
    elif cond == "returned_40mm":
        poses[name] = _turn(clean[name], centre, 40.0 * _unit(rng), np.zeros(3))
    return poses, raw, [name]


def _good_frames(cond: str, k: int, names: list[str], clean: dict) -> dict:
    """Each bone's earlier good frames: the two before ``k``; see ``returned_40mm``."""
    before = [j for j in (k - 2, k - 1) if j >= 0]
    if cond != "returned_40mm":
        return {n: [(j, clean[j][n]) for j in before] for n in names}
    gone = max(0, k - 1 - RETURN_GAP)
    old = [j for j in (gone - 1, gone) if j >= 0]
    back = names[k % len(names)]
    return {n: [(j, clean[j][n]) for j in (old if n == back else sorted({*old, *before}))]
            for n in names}


def measure(folder: Path, *, reference: int, noise: float, pad: int, seed: int,
            judge: int | None = None) -> dict:
    """Judge every frame of a trial under every condition; return counts per condition."""
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.detection import planted_statuses
    from fluorotrack.tracking.loop import Tracker

    trial = load_trial(folder)
    tracker = Tracker(trial)
    names = list(tracker.bones)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    rng = np.random.default_rng(seed)
    rng_returned = np.random.default_rng([seed, 40])  # the other conditions' draws as before
    clean = {}
    for k in range(trial.n_frames):
        clean[k] = {n: _turn(truth[n][k], tracker.bones[n].centroid,
                             rng.normal(0.0, noise, 3), np.radians(rng.normal(0.0, noise, 3)))
                    for n in names}
    ref: dict[str, tuple[list[float], list[float]]] = {n: ([], []) for n in names}
    first = max(1, min(reference, trial.n_frames - 1))
    for k in range(first):  # the references: clean frames judged as a run's first frames
        _, scores, supports = planted_statuses(tracker, k, tracker.raw_images(k), clean[k],
                                               {n: [] for n in names}, ref)
        for n in names:
            ref[n][0].append(scores[n])
            ref[n][1].append(supports.get(n, float("nan")))
    counts = {c: {"planted": 0, "failed": 0, "low-score": 0, "beside": 0, "beside_flagged": 0,
                  "reasons": {}, "rules": {}, "alone": {}, "beside_rules": {}}
              for c in CONDITIONS}
    last = trial.n_frames if judge is None else min(trial.n_frames, first + judge)
    for k in range(first, last):
        raw = tracker.raw_images(k)
        for cond in CONDITIONS:
            poses, images, planted = _planted(
                cond, k, names, clean[k], raw, tracker,
                rng_returned if cond == "returned_40mm" else rng, pad)
            good = _good_frames(cond, k, names, clean)
            status, _, _ = planted_statuses(tracker, k, images, poses, good, ref)
            row = counts[cond]
            for n, verdict in status.items():
                is_planted = n in planted or cond == "clean"
                if is_planted:
                    row["planted"] += 1
                    if verdict.status != "ok":
                        row[verdict.status] += 1
                        rule = verdict.reason.split(" ")[0] if verdict.reason else "?"
                        row["reasons"][rule] = row["reasons"].get(rule, 0) + 1
                        _count_rules(row["rules"], verdict.reason, row["alone"])
                else:
                    row["beside"] += 1
                    row["beside_flagged"] += verdict.status != "ok"
                    if verdict.status != "ok":
                        _count_rules(row["beside_rules"], verdict.reason)
    for row in counts.values():
        row["detected"] = (row["failed"] + row["low-score"]) / max(row["planted"], 1)
        row["beside_rate"] = row["beside_flagged"] / max(row["beside"], 1)
    return {"frames_judged": last - first, "bones": names, "conditions": counts}


def _count_rules(counts: dict, reason: str, alone: dict | None = None) -> None:
    """Count every rule of a reason (its ``; ``-joined parts, by their first word).

    ``alone``: also counts the rule of a reason that has one rule only (what no other
    rule would have flagged).
    """
    rules = {part.split(" ")[0].rstrip(":") for part in (reason or "?").split("; ")}
    for rule in rules:
        counts[rule] = counts.get(rule, 0) + 1
    if alone is not None and len(rules) == 1:
        rule = next(iter(rules))
        alone[rule] = alone.get(rule, 0) + 1


def plant_trial(src: Path, dst: Path, *, blank: tuple[int, ...], occluded: str,
                occluded_frames: tuple[int, ...], pad: int, shape: str = "box") -> Path:
    """Copy a trial (links to its files) with blank frames and one bone occluded in both views.

    Blank frames: every view a uniform image (its median grey). Occluded: the bone's true
    silhouette (dilated by ``pad``) or its box (``shape``, :data:`OCCLUDER_SHAPES`) filled
    with the view's darkest grey.
    """
    import shutil

    from fluorotrack.io.images import write_tiff16
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.loop import Tracker

    trial = load_trial(src)
    tracker = Tracker(trial)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, symlinks=True, ignore=shutil.ignore_patterns("images"))
    for cam in tracker.cameras:
        out = dst / "images" / cam
        out.mkdir(parents=True)
        for k in range(trial.n_frames):
            raw = {cam: trial.frames[cam].read(k)}
            if k in blank:
                raw = {cam: np.full_like(raw[cam], np.median(raw[cam]))}
            elif k in occluded_frames:
                raw = _occlude(raw, tracker, occluded, truth[occluded][k], [cam], pad, shape)
            write_tiff16(out / f"{k:04d}.tif", raw[cam].astype(np.uint16))
    return dst


def track_planted(folder: Path, *, frames: int, blank: tuple[int, ...], occluded: str,
                  occluded_frames: tuple[int, ...], pad: int, predictor: str | None = None,
                  recovery: str | None = None, shift: bool | None = None,
                  hold: bool | None = None, work: Path | None = None,
                  shape: str = "box") -> dict:
    """Track a planted copy of a trial; report what was flagged, recovered and lost.

    The copy is written beside the trial, or into ``work`` (a read-only trial).
    """
    from fluorotrack.evaluation.errors import compute_errors
    from fluorotrack.io.poses import poses_by_bone, read_poses_csv
    from fluorotrack.io.trial import load_trial
    from fluorotrack.tracking.loop import Tracker, TrackingOptions, frame_order

    planted = plant_trial(folder, (work or folder.parent) / f"{folder.name}-planted", blank=blank,
                          occluded=occluded, occluded_frames=occluded_frames, pad=pad,
                          shape=shape)
    trial = load_trial(planted)
    options = TrackingOptions.from_mapping({
        **(trial.options or {}).get("tracking", {}),
        **({"predictor": predictor} if predictor else {}),
        **({"recovery": recovery} if recovery else {}),
        **({"shift": shift} if shift is not None else {}),
        **({"hold": hold} if hold is not None else {})})
    out = planted / f"track-{options.predictor}-{options.recovery}"
    t0 = time.perf_counter()
    summary = Tracker(trial, options=options).run(
        out, frame_order(0, min(frames, trial.n_frames)), overwrite=True)
    truth = poses_by_bone(read_poses_csv(trial.truth))
    result = poses_by_bone(read_poses_csv(out / "poses.csv"))
    anat = {b.name: b.tf_model_anat for b in trial.load_bones().values()}
    table = compute_errors(truth, result, anat)
    planted_at = {b: set(blank) | (set(occluded_frames) if b == occluded else set())
                  for b in summary.failed_frames}
    lost = {b: sorted(set(summary.failed_frames[b]) - planted_at[b]) for b in planted_at}
    missed = {b: sorted(planted_at[b] - set(summary.flagged_frames[b])) for b in planted_at}
    return {"frames": summary.frames, "predictor": options.predictor,
            "recovery": options.recovery, "blank": list(blank), "occluded": occluded,
            "occluded_frames": list(occluded_frames), "occluder_shape": shape,
            "outcome": summary.outcome(),
            "planted_not_flagged": missed, "failed_beyond_planted": lost,
            "back_after": back_after(out, blank, occluded, occluded_frames),
            "errors": _errors_per_frame(table), "seconds_per_frame":
            (time.perf_counter() - t0) / max(summary.frames, 1)}


def back_after(out: Path, blank: tuple[int, ...], occluded: str,
               occluded_frames: tuple[int, ...]) -> dict:
    """Per planted event, per bone: frames after it until the bone is ``ok`` again.

    Events: each blank frame (every bone) and the occluded run (the occluded bone only);
    1 means ``ok`` in the first frame after the event, None: not ``ok`` again in the run.
    """
    records = [json.loads(line) for line in (out / "frames.jsonl").read_text().splitlines()]
    status = {int(r["frame"]): r["status"] for r in records}
    events = [(f"blank {k}", k, None) for k in blank]
    if occluded_frames:
        events.append((f"{occluded} occluded {min(occluded_frames)}-{max(occluded_frames)}",
                       max(occluded_frames), occluded))
    result: dict = {}
    for label, last, only in events:
        per_bone = {}
        for bone in (status[min(status)] if status else {}):
            if only is not None and bone != only:
                continue
            after = [k for k in sorted(status) if k > last]
            back = next((k - last for k in after if status[k][bone] == "ok"), None)
            per_bone[bone] = back
        if any(k > last for k in status):
            result[label] = per_bone
    return result


def _errors_per_frame(table) -> dict:
    out: dict = {}
    for i, (bone, frame) in enumerate(zip(table.bones, table.frames, strict=True)):
        mm = float(np.max(np.abs(table.translation[i])))  # worst axis
        deg = float(np.max(np.abs(table.rotation[i])))
        out.setdefault(bone, {})[int(frame)] = [round(mm, 3), round(deg, 3)]
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="bench_detect", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="tiny trial, figures meaningless")
    parser.add_argument("--preset", default="spine4-dynamic-real")
    parser.add_argument("--binning", type=int, default=2)
    parser.add_argument("--frames", type=int, default=None,
                        help="frames of the simulated trial (default: the preset's)")
    parser.add_argument("--judge", type=int, default=12,
                        help="frames judged after the reference frames")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference", type=int, default=5,
                        help="first frames whose clean scores are the rules' references")
    parser.add_argument("--noise", type=float, default=0.15,
                        help="error of the clean poses, mm and deg per axis")
    parser.add_argument("--occluder-px", type=int, default=5)
    parser.add_argument("--occluder-shape", choices=OCCLUDER_SHAPES, default="box",
                        help="the planted run's occluder: the bone's silhouette box (it hides "
                        "parts of the neighbours too) or its silhouette (default box)")
    parser.add_argument("--track-planted", type=int, default=0, metavar="N",
                        help="also track the first N frames of a copy with blank frames "
                        "--blank and bone --occluded hidden in --occluded-frames")
    parser.add_argument("--blank", default="6,12,18")
    parser.add_argument("--occluded", default="L1")
    parser.add_argument("--occluded-frames", default="8:13")
    parser.add_argument("--predictor", default=None, help="of the planted run")
    parser.add_argument("--recovery", default=None, help="of the planted run")
    parser.add_argument("--shift", choices=("on", "off"), default=None,
                        help="[tracking] shift of the planted run (default: unset)")
    parser.add_argument("--hold", choices=("on", "off"), default=None,
                        help="[tracking] hold of the planted run (default: unset, on)")
    parser.add_argument("--trial", default=None,
                        help="an existing simulated trial folder (default: simulated into "
                        "the cache at --preset, --binning, --frames)")
    parser.add_argument("--work", default=None,
                        help="folder of the planted copy (default: beside the trial)")
    args = parser.parse_args(argv)
    if args.smoke:  # the trial of bench_track's smoke run
        args.preset, args.binning, args.frames, args.reference = "spine4-fast", 16, 2, 1
    folder = (Path(args.trial) if args.trial
              else _trial(args.preset, args.binning, args.frames, args.seed))
    t0 = time.perf_counter()
    result = measure(folder, reference=args.reference, noise=args.noise,
                     pad=args.occluder_px, seed=args.seed,
                     judge=None if args.smoke else args.judge)
    result.update(trial=str(folder), preset=args.preset, binning=args.binning,
                  wall_s=time.perf_counter() - t0)
    if args.track_planted:
        a, b = (int(v) for v in args.occluded_frames.split(":"))
        result["planted_run"] = track_planted(
            folder, frames=args.track_planted,
            blank=tuple(int(v) for v in args.blank.split(",")), occluded=args.occluded,
            occluded_frames=tuple(range(a, b)), pad=args.occluder_px,
            predictor=args.predictor, recovery=args.recovery,
            shift=None if args.shift is None else args.shift == "on",
            hold=None if args.hold is None else args.hold == "on",
            work=Path(args.work) if args.work else None, shape=args.occluder_shape)
        print(json.dumps({k: v for k, v in result["planted_run"].items() if k != "errors"}),
              file=sys.stderr)
    print(f"\n{args.preset} (binning {args.binning}), {result['frames_judged']} frames judged",
          file=sys.stderr)
    print(f"{'condition':<22}{'planted':>8}{'failed':>8}{'low':>6}{'detected':>10}"
          f"{'beside flagged':>16}", file=sys.stderr)
    for cond, row in result["conditions"].items():
        print(f"{cond:<22}{row['planted']:>8}{row['failed']:>8}{row['low-score']:>6}"
              f"{row['detected']:>10.0%}{row['beside_flagged']:>9}/{row['beside']:<6}",
              file=sys.stderr)
    return result


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2, default=float))
