"""What AB3DMOT's ``scripts/KITTI/evaluate.py`` prints on stdout, made from our results of the ``ab3dmot``
protocol: the same text, line for line, so a run of the script can be compared with ``diff`` (and the
eval ``--out`` folder carries the log that published tables quote)."""

from __future__ import annotations

from dft_bench.eval.ab3dmot_protocol import ClearResult, SamotaResult

#: The script evaluates the classes in this order.
SCRIPT_CLASS_ORDER = ("cyclist", "pedestrian", "car")
_RULE = "=" * 80


def _point(res: ClearResult) -> str:
    """``createSummary_simple``: one recall point's table."""
    title = f"evaluation with confidence threshold {res.threshold:f}, recall {res.recall_point:f}"
    title = title.center(80, "=")
    header = " sMOTA   MOTA   MOTP    MT     ML     IDS  FRAG    F1   Prec  Recall  FAR     TP    FP    FN"
    values = (
        f"{res.sMOTA:.4f} {res.MOTA:.4f} {res.MOTP:.4f} {res.MT:.4f} {res.ML:.4f} {res.IDS:5d} {res.FRAG:5d} "
        f"{res.F1:.4f} {res.precision:.4f} {res.recall:.4f} {res.FAR:.4f} {res.TP:5d} {res.FP:5d} {res.FN:5d}"
    )
    return "\n".join([title, header, values, _RULE])


def _entry(key: str, value: float | int | None) -> str:
    """``printEntry``: the key padded to 70 characters, an int in 10 digits, a float with 4 decimals."""
    if isinstance(value, int):
        return key.ljust(70) + f"{value:10d}"
    return key.ljust(70) + f"{float(value or 0.0):10.4f}"


def _details(res: ClearResult) -> str:
    """``createSummary_details``: the best single threshold's results."""
    rows: list[tuple[str, float | int | None] | None] = [
        ("Multiple Object Tracking Accuracy (MOTA)", res.MOTA),
        ("Multiple Object Tracking Precision (MOTP)", res.MOTP),
        ("Multiple Object Tracking Accuracy (MOTAL)", res.MOTAL),
        ("Multiple Object Detection Accuracy (MODA)", res.MODA),
        ("Multiple Object Detection Precision (MODP)", res.MODP), None,
        ("Recall", res.recall), ("Precision", res.precision), ("F1", res.F1), ("False Alarm Rate", res.FAR),
        None,
        ("Mostly Tracked", res.MT), ("Partly Tracked", res.PT), ("Mostly Lost", res.ML), None,
        ("True Positives", res.TP), ("Ignored True Positives", res.ignored_TP), ("False Positives", res.FP),
        ("False Negatives", res.FN), ("Ignored False Negatives", res.ignored_FN), ("ID-switches", res.IDS),
        ("Fragmentations", res.FRAG), None,
        ("Ground Truth Objects (Total)", res.gt_objects),
        ("Ignored Ground Truth Objects", res.ignored_gt_objects),
        ("Ground Truth Trajectories", res.gt_trajectories), None,
        ("Tracker Objects (Total)", res.tracker_objects),
        ("Ignored Tracker Objects", res.ignored_tracker_objects),
        ("Tracker Trajectories", res.tracker_trajectories),
    ]
    lines = ["evaluation: best results with single threshold".center(80, "=")]
    lines += ["" if r is None else _entry(*r) for r in rows]
    return "\n".join([*lines, _RULE])


def _averages(res: SamotaResult) -> str:
    return "\n".join(["evaluation: average over recall".center(80, "="), " sAMOTA  AMOTA  AMOTP ",
                      f"{res.sAMOTA:.4f} {res.AMOTA:.4f} {res.AMOTP:.4f}", _RULE])


def script_printout(results: dict[str, SamotaResult], sim: str, n_sequences: int) -> str:
    """The script's stdout for the classes in ``results`` (``{class: result}`` of the ``ab3dmot``
    protocol), in its class order; a class with no tracker trajectory is skipped as the script skips it."""
    lines = [f"Processing Result for KITTI {sim.upper()} MOT Benchmark"]
    for cls in SCRIPT_CLASS_ORDER:
        res = results.get(cls)
        if res is None or res.best is None:
            continue
        lines += ["Loading Results - Success", f"Evaluate Object Class: {cls.upper()}",
                  "Loading Groundtruth - Success", f"Loaded {n_sequences} Sequences.", "Start Evaluation..."]
        lines += [_point(p) for p in res.curve]
        lines += [_details(res.best), _averages(res)]
    lines.append("Thank you for participating in our benchmark!" if len(lines) > 1
                 else "The uploaded results could not be evaluated. Check for format errors.")
    return "\n".join(lines) + "\n"
