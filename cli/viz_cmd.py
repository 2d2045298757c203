"""`dft track-show`: BEV pictures (PNG / PDF strip) and an animation of a tracker's results on a sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from dft_cli.common import console, input_errors, progress_bar

from dft_data.errors import DftInputError


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(t) for t in text.replace(",", " ").split())
    except ValueError:
        msg = f"expected frame numbers such as '10,20,30', got {text!r}"
        raise DftInputError("--strip-frames", msg) from None


def track_show_command(
    root: Annotated[Path, typer.Argument(help="KITTI tracking root: calib, labels (scans, image_02).")],
    trackers_dir: Annotated[
        Path, typer.Argument(help="Results: DIR/<name>/data/SSSS.txt, DIR/data/, DIR/data_0/, DIR/SSSS.txt.")
    ],
    seq: Annotated[str, typer.Option(help="Sequence, e.g. 16 or 0016.")],
    out: Annotated[Path, typer.Option(help="Output folder (not inside ROOT or TRACKERS_DIR).")],
    tracker: Annotated[str | None, typer.Option(help="Tracker to draw (default: every one found).")] = None,
    frames: Annotated[
        str | None, typer.Option(help="Frames A:B (A to B-1, like a Python slice; default: all).")
    ] = None,
    sim: Annotated[str, typer.Option(help="Match similarity: bev, 3d or 2d IoU.")] = "bev",
    iou: Annotated[float, typer.Option(help="Match threshold (IoU).")] = 0.5,
    strip: Annotated[int, typer.Option(help="Frames in the PNG / PDF strip, evenly spread.")] = 4,
    strip_frames: Annotated[
        str | None, typer.Option(help="Exact frames of the strip, e.g. '10,20,30' (overrides --strip).")
    ] = None,
    trail: Annotated[int, typer.Option(help="Centres in each track's trail.")] = 10,
    video: Annotated[
        str, typer.Option(help="Animation: gif, mp4 (ffmpeg on the PATH or the video extra) or none.")
    ] = "gif",
    subset: Annotated[str, typer.Option(help="Subset of ROOT: training or testing.")] = "training",
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Draw TRACKERS_DIR's boxes on sequence --seq from above, with ground truth, false positives, misses and
    identity switches marked, as OUT/<tracker>_<seq>.png / .pdf / .gif and _events.csv."""
    from dft_bench.viz.track_show import ShowConfig, track_show

    with input_errors():
        try:
            cfg = ShowConfig(sim=sim, iou=iou, strip=strip, strip_at=_ints(strip_frames or ""), trail=trail,
                             video=video)
        except ValueError as e:
            raise DftInputError("options", str(e)) from None
        with progress_bar(progress) as bar:
            task = bar.add_task("drawing frames", total=None)
            results = track_show(root, trackers_dir, seq, out, tracker=tracker, frames=frames, config=cfg,
                                 subset=subset, on_frame=lambda: bar.advance(task))
    for r in results:
        tp, fp, miss, sw = r.counts
        console.print(
            f"{r.tracker} {r.seq} frames {r.frames.start}-{r.frames.stop - 1}: TP {tp}, FP {fp}, "
            f"miss {miss}, ID switches {sw} -> {', '.join(str(f) for f in r.files)}",
            highlight=False,
        )


def register(app: typer.Typer) -> None:
    app.command("track-show")(track_show_command)
