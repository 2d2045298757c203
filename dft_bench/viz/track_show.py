"""``dft track-show``: pictures of a tracker's results on one sequence (the paper's visualisation of MOT
results).

For each tracker of TRACKERS_DIR (any layout of :func:`dft_bench.eval.layouts.resolve_tracker_files`)
and the chosen frames of sequence S, written to OUT:

- ``<tracker>_<S>.png`` (``dpi``, default 200) and ``.pdf``: a strip of a few frames side by side, from
  above, with the camera image above each when the root has ``image_02/S/FFFFFF.png``;
- ``<tracker>_<S>.gif`` (or ``.mp4`` through ffmpeg, or nothing): every chosen frame, 10 per second;
- ``<tracker>_<S>_events.csv``: what was marked, one line per box: frame, kind (tp, fp, miss),
  type, track id, ground-truth id, idsw (0/1), BEV centre x, y (m, lidar frame).

The styles are :mod:`dft_bench.viz.draw`'s; the matching is :mod:`dft_bench.viz.events`' (CLEAR's rule, per
class, BEV IoU >= 0.5 by default).
"""

from __future__ import annotations

import io
import shutil
import subprocess
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread
from numpy.typing import NDArray
from PIL import Image

from dft_bench.eval.config import CLASS_RULES, SIMS
from dft_bench.eval.layouts import check_output_folder, resolve_tracker_files, select_tracker
from dft_bench.viz.draw import View, choose_view, draw_bev, draw_image, legend_handles
from dft_bench.viz.scene import NOT_SCORED, ShowSequence, load_sequence
from dft_data.atomic import atomic_path, write_bytes, write_text
from dft_data.errors import DftInputError
from dft_data.kitti.root import TrackingRoot
from dft_data.kitti.splits import normalise_sequence

VIDEOS = ("gif", "mp4", "none")


@dataclass(frozen=True)
class ShowConfig:
    """Settings of the pictures.

    sim / iou: the similarity (2d, bev or 3d IoU) and threshold that match tracker boxes to ground truth of
    their class; classes: the matched classes (other ground truth is drawn, never matched); trail: centres
    per trail; strip: frames in the PNG / PDF strip, evenly spread over the chosen frames, unless strip_at
    names them (each within the chosen frames); video: gif, mp4 (through :func:`find_ffmpeg`) or none;
    fps: video frames per second; dpi / video_dpi: resolution of the strip and of the video; max_points:
    lidar points drawn per panel at most (every k-th point beyond).
    """

    sim: str = "bev"
    iou: float = 0.5
    classes: tuple[str, ...] = ("car", "pedestrian", "cyclist")
    trail: int = 10
    strip: int = 4
    strip_at: tuple[int, ...] = ()
    video: str = "gif"
    fps: float = 10.0
    dpi: int = 200
    video_dpi: int = 100
    max_points: int = 40_000

    def __post_init__(self) -> None:
        if self.sim not in SIMS:
            raise ValueError(f"sim must be one of {', '.join(SIMS)}, got {self.sim!r}")
        if not 0.0 < self.iou <= 1.0:
            raise ValueError("iou must be in (0, 1]")
        if not self.classes or any(c not in CLASS_RULES for c in self.classes):
            raise ValueError(f"classes must be among {', '.join(CLASS_RULES)}")
        if self.video not in VIDEOS:
            raise ValueError(f"video must be one of {', '.join(VIDEOS)}, got {self.video!r}")
        if self.trail < 1 or self.strip < 1 or self.fps <= 0 or self.max_points < 1:
            raise ValueError("trail, strip, fps and max_points must be positive")
        if self.dpi < 200:
            raise ValueError("dpi must be at least 200")
        if self.video_dpi < 50:
            raise ValueError("video_dpi must be at least 50")


@dataclass(frozen=True)
class ShowResult:
    """What one tracker's pictures show: the files written and (TP, FP, misses, identity switches) summed
    over the chosen frames."""

    tracker: str
    seq: str
    frames: range
    files: tuple[Path, ...]
    counts: tuple[int, int, int, int]


def parse_frames(text: str | None, num_frames: int) -> range:
    """Frames ``A:B`` (A to B-1, either end optional, as a Python slice) or a single ``A``; all if None."""
    if text is None:
        return range(num_frames)
    parts = text.split(":")
    try:
        if len(parts) == 1:
            start = int(parts[0])
            stop = start + 1
        elif len(parts) == 2:
            start = int(parts[0]) if parts[0].strip() else 0
            stop = int(parts[1]) if parts[1].strip() else num_frames
        else:
            raise ValueError
    except ValueError:
        raise DftInputError("--frames", f"expected A:B (frames A to B-1), got {text!r}") from None
    if not 0 <= start < stop <= num_frames:
        raise DftInputError("--frames", f"{text!r} is not within frames 0..{num_frames - 1} (A < B)")
    return range(start, stop)


def strip_frames(frames: range, count: int, at: tuple[int, ...] = ()) -> list[int]:
    """The frames ``at`` (sorted, each in ``frames``) or else ``count`` frames spread evenly over
    ``frames``, first and last included (fewer if it is short)."""
    if at:
        outside = [f for f in at if f not in frames]
        if outside:
            msg = f"frame {outside[0]} is not among the chosen frames {frames.start}..{frames.stop - 1}"
            raise DftInputError("--strip-frames", msg)
        return sorted(set(at))
    picks = np.linspace(frames.start, frames.stop - 1, min(count, len(frames)))
    return sorted({int(round(f)) for f in picks})


class _Frames:
    """Per-frame inputs of a root: lidar points and camera images, when it has them."""

    def __init__(self, root: TrackingRoot, seq: str, max_points: int) -> None:
        self.root, self.seq, self.max_points = root, seq, max_points
        self.scans = set(root.scan_frames(seq)) if root.has_scans(seq) else set()

    def points(self, frame: int) -> NDArray[np.float32] | None:
        if frame not in self.scans:
            return None
        p = self.root.read_scan(self.seq, frame)
        stride = -(-len(p) // self.max_points)
        return np.asarray(p[::stride])

    def image_path(self, frame: int) -> Path:
        return self.root.base / "image_02" / self.seq / f"{frame:06d}.png"

    def image(self, frame: int) -> NDArray[np.floating] | None:
        path = self.image_path(frame)
        if not path.is_file():
            return None
        try:
            return imread(path)
        except (OSError, ValueError, SyntaxError) as e:
            raise DftInputError(path, f"not a readable PNG image ({e})") from None


@dataclass(frozen=True)
class _Layout:
    """A figure of columns (camera image above, BEV below) in inches."""

    figure: Figure
    columns: list[tuple[Axes | None, Axes]]


def _layout(n_cols: int, view: View, image_hw: tuple[int, int] | None, panel_w: float,
            n_legend: int, legend_cols: int) -> _Layout:
    left, right, gap_x, top, gap_img, below = 0.75, 0.3, 0.8, 0.85, 0.12, 0.55
    legend_h = 0.24 * -(-n_legend // legend_cols) + 0.15
    img_h = panel_w * image_hw[0] / image_hw[1] if image_hw else 0.0
    bev_h = panel_w * view.aspect
    width = left + right + n_cols * panel_w + (n_cols - 1) * gap_x
    height = top + img_h + (gap_img if image_hw else 0.0) + bev_h + below + legend_h
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    columns: list[tuple[Axes | None, Axes]] = []
    for c in range(n_cols):
        x = (left + c * (panel_w + gap_x)) / width
        bev_bottom = below + legend_h
        bev = fig.add_axes((x, bev_bottom / height, panel_w / width, bev_h / height))
        img = None
        if image_hw:
            img = fig.add_axes((x, (bev_bottom + bev_h + gap_img) / height, panel_w / width, img_h / height))
        columns.append((img, bev))
    return _Layout(fig, columns)


def _title(show: ShowSequence, frame: int) -> str:
    if not show.has_gt:
        return f"frame {frame} (no ground truth)"
    tp, fp, miss, sw = show.counts(frame)
    return f"frame {frame}:  TP {tp}   FP {fp}   miss {miss}   ID switch {sw}"


def _draw_column(cols: tuple[Axes | None, Axes], show: ShowSequence, frame: int, view: View, frames: _Frames,
                 cfg: ShowConfig) -> None:
    img_ax, bev_ax = cols
    draw_bev(bev_ax, show, frame, view, frames.points(frame), cfg.trail)
    top = bev_ax
    if img_ax is not None:
        image = frames.image(frame)
        if image is None:
            img_ax.text(0.5, 0.5, "no camera image", ha="center", va="center", transform=img_ax.transAxes)
            img_ax.set_axis_off()
        else:
            draw_image(img_ax, show, frame, image)
        top = img_ax
    top.set_title(_title(show, frame), fontsize=9, loc="left")


def _figure(show: ShowSequence, n_cols: int, drawn: Iterable[int], view: View, frames: _Frames,
            cfg: ShowConfig, panel_w: float, legend_cols: int) -> _Layout:
    """A figure of ``n_cols`` columns with its suptitle and legend, and a camera row when one of the
    ``drawn`` frames has an image (sized as the first one found)."""
    image_hw = None
    first = next((f for f in drawn if frames.image_path(f).is_file()), None)
    if first is not None:
        im = frames.image(first)
        assert im is not None
        image_hw = (int(im.shape[0]), int(im.shape[1]))
    handles = legend_handles(show.has_gt, bool(frames.scans), cfg.trail, cfg.sim.upper(), cfg.iou)
    lay = _layout(n_cols, view, image_hw, panel_w, len(handles), legend_cols)
    sim = {"2d": "2D image", "bev": "BEV", "3d": "3D"}[cfg.sim]
    lay.figure.suptitle(
        f"{show.tracker}, sequence {show.seq}: matched per class at {sim} IoU >= {cfg.iou:g}",
        x=0.5, y=1.0 - 0.12 / lay.figure.get_figheight(), va="top", fontsize=11,
    )
    lay.figure.legend(handles=handles, loc="lower center", ncol=legend_cols, fontsize=7.5, frameon=False,
                      bbox_to_anchor=(0.5, 0.02 / lay.figure.get_figheight()))
    return lay


def _strip(show: ShowSequence, picks: list[int], view: View, frames: _Frames, cfg: ShowConfig,
           png: Path, pdf: Path) -> None:
    lay = _figure(show, len(picks), picks, view, frames, cfg, panel_w=4.4,
                  legend_cols=min(4, max(2, len(picks))))
    for cols, f in zip(lay.columns, picks, strict=True):
        _draw_column(cols, show, f, view, frames, cfg)
    with atomic_path(png) as tmp:
        lay.figure.savefig(tmp, format="png", dpi=cfg.dpi, metadata={"Software": None})
    with atomic_path(pdf) as tmp:
        lay.figure.savefig(tmp, format="pdf", dpi=cfg.dpi, metadata={"CreationDate": None, "Creator": None})


def _video_frames(show: ShowSequence, frames_range: range, view: View, frames: _Frames, cfg: ShowConfig,
                  on_frame: Callable[[], None] | None) -> Iterator[NDArray[np.uint8]]:
    """RGB images (H, W, 3) of each frame, one at a time, on one reused figure."""
    lay = _figure(show, 1, frames_range, view, frames, cfg, panel_w=6.0, legend_cols=2)
    fig = lay.figure
    fig.set_dpi(cfg.video_dpi)
    img_ax, bev_ax = lay.columns[0]
    for f in frames_range:
        bev_ax.cla()
        if img_ax is not None:
            img_ax.cla()
        _draw_column((img_ax, bev_ax), show, f, view, frames, cfg)
        fig.canvas.draw()
        yield np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        if on_frame is not None:
            on_frame()


def _write_gif(images: Iterator[NDArray[np.uint8]], path: Path, fps: float) -> None:
    frames = [Image.fromarray(a).convert("P", palette=Image.Palette.ADAPTIVE, colors=256) for a in images]
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps),
                   loop=0)
    write_bytes(path, buf.getvalue())


def find_ffmpeg() -> str | None:
    """The ffmpeg to encode mp4 with: the one on the PATH, else the binary of the ``imageio-ffmpeg``
    wheel (the ``video`` extra), else None."""
    found = shutil.which("ffmpeg")
    if found is not None:
        return found
    try:
        import imageio_ffmpeg
    except ImportError:
        return None
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError:  # the wheel's binary is missing for this platform
        return None


def _write_mp4(images: Iterator[NDArray[np.uint8]], path: Path, fps: float, ffmpeg: str) -> None:
    first = next(images)
    h, w = first.shape[:2]
    with atomic_path(path) as tmp:
        cmd = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps:g}", "-i", "-", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-vcodec", "libx264",
               "-pix_fmt", "yuv420p", "-f", "mp4", str(tmp)]
        with subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
            assert proc.stdin is not None
            for a in (first, *images):
                proc.stdin.write(np.ascontiguousarray(a).tobytes())
            _, err = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"ffmpeg failed: {err.decode(errors='replace').strip()}")


def _events_csv(show: ShowSequence, frames_range: range) -> str:
    lines = ["frame,kind,type,track_id,gt_id,idsw,x,y"]
    for f in frames_range:
        for r in show.trk_rows(f):
            if show.trk_match[r] == NOT_SCORED:
                continue
            m = int(show.trk_match[r])
            kind, gt_id = ("tp", int(show.gt.track_id[m])) if m >= 0 else ("fp", -1)
            x, y = show.trk_boxes[r, :2]
            lines.append(f"{f},{kind},{show.trk.type[r]},{show.trk.track_id[r]},{gt_id},"
                         f"{int(show.trk_idsw[r])},{x:.3f},{y:.3f}")
        for r in show.gt_rows(f):
            if show.gt_match[r] == -1:
                x, y = show.gt_boxes[r, :2]
                lines.append(f"{f},miss,{show.gt.type[r]},-1,{show.gt.track_id[r]},0,{x:.3f},{y:.3f}")
    return "\n".join(lines) + "\n"


def track_show(
    root: str | Path,
    trackers_dir: str | Path,
    seq: str | int,
    out: str | Path,
    tracker: str | None = None,
    frames: str | None = None,
    config: ShowConfig | None = None,
    subset: str = "training",
    on_frame: Callable[[], None] | None = None,
) -> list[ShowResult]:
    """Write the pictures of sequence ``seq`` for ``tracker`` (default: every tracker found) into ``out``.

    ``frames``: ``A:B`` as for :func:`parse_frames`; ``on_frame`` is called after each video frame (and once
    per chosen frame when there is no video)."""
    cfg = config or ShowConfig()
    out = Path(out)
    tr = TrackingRoot(root, subset)
    seq = normalise_sequence(seq)
    found = resolve_tracker_files(trackers_dir)
    chosen = dict([select_tracker(found, tracker, trackers_dir)]) if tracker is not None else found
    check_output_folder(out, {"KITTI root": root, "trackers folder": trackers_dir})
    ffmpeg = find_ffmpeg() if cfg.video == "mp4" else None
    if cfg.video == "mp4" and ffmpeg is None:
        raise DftInputError("--video", "mp4 needs ffmpeg on the PATH or the video extra "
                            "(pip install 'detflowtrack[video]'); use --video gif")
    shows = {name: load_sequence(tr, folder, name, seq, cfg.sim, cfg.iou, cfg.classes)
             for name, folder in chosen.items()}
    results = []
    for name, show in shows.items():
        rng = parse_frames(frames, show.num_frames)
        per_frame = _Frames(tr, seq, cfg.max_points)
        drawn = np.concatenate([show.trk.frame, show.gt.frame])
        in_range = (drawn >= rng.start) & (drawn < rng.stop)
        boxes = np.concatenate([show.trk_boxes, show.gt_boxes])
        keep = in_range & np.concatenate([np.ones(len(show.trk), bool), show.gt.type != "dontcare"])
        view = choose_view(boxes[keep])
        stem = out / f"{name}_{seq}"
        files = [stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".pdf")]
        _strip(show, strip_frames(rng, cfg.strip, cfg.strip_at), view, per_frame, cfg, files[0], files[1])
        if cfg.video != "none":
            video = stem.with_name(f"{stem.name}.{cfg.video}")
            images = _video_frames(show, rng, view, per_frame, cfg, on_frame)
            if ffmpeg is None:
                _write_gif(images, video, cfg.fps)
            else:
                _write_mp4(images, video, cfg.fps, ffmpeg)
            files.append(video)
        elif on_frame is not None:
            for _ in rng:
                on_frame()
        csv = stem.with_name(stem.name + "_events.csv")
        write_text(csv, _events_csv(show, rng))
        files.append(csv)
        totals = np.array([show.counts(f) for f in rng]).sum(axis=0)
        results.append(ShowResult(name, seq, rng, tuple(files), tuple(int(v) for v in totals)))
    return results
