"""The fitted detector model: what :mod:`dft_bench.detections.fit` estimates and
:mod:`dft_bench.detections.simulator` draws from. Plain tables, stored as a small human-readable JSON.

Per class (Car, Pedestrian, Cyclist):
- ``detect``: the detected / missed state of each labelled track is a two-state Markov chain over its
  frames. In a cell (BEV range bin x occlusion 0..3 x truncated 0 / >0; tables [range][occlusion][truncated])
  the chain starts detected with ``p_first``, stays detected with ``p_stay`` and comes back from a miss with
  ``p_recover`` times ``recover_age_factor`` [frames missed so far: 1, ..., >= 6], a detected track is lost
  with ``(1 - p_stay)`` times ``miss_age_factor`` [frames detected so far: 1, 2, >= 3]; with a scan,
  ``points_factor`` [points-in-box bin, lower edges ``points_edges``] scales both transitions;
  on the rows 0, 1, 2 frames before the last of the track's segment of consecutive frames,
  ``end_loss_factor`` scales the loss probability and ``end_hit_factor`` the start and recovery
  probabilities (objects leaving the view are lost first and do not come back). Tracks differ
  in detectability: a track's latent normal u shifts the logits of its start, stay and recover
  probabilities by ``detectability_sigma[k] * u`` (loadings (start, stay, recover): a track's ease of
  starting, staying and recovering need not be one number), the tables being population averages (a cell's
  conditional logit a solves E_u[sigmoid(a + sigma_k u)] = p) at the reference ages, the last hit age and
  the first miss age, whose factors are 1, away from segment ends (:mod:`dft_bench.detections.chain`). A
  track is hidden (never detected) with ``p_hidden`` [range bin of its nearest frame]. ``max_forward`` is
  the detector's reach (m, forward lidar coordinate of a labelled box's centre): rows beyond it are never
  detected and the chain restarts after them.
- ``neighbour``: the same chain (scalars) for the neighbour types (Van for Car, Person for Pedestrian),
  whose detections carry the class's name.
- ``errors``: localisation errors against the labelled boxes: BEV error along the sensor's ray of the box's
  near face, the centre's error across the ray, dz, log size ratios l, w, h, and yaw without 180-degree flips
  (:data:`ERROR_COMPONENTS`), as quantiles per quality bin (``6 * range bin + 2 k + f``, k: 0 clear, 1
  occluded, 2 truncated; f: 1 when the sensor sees two faces of the box, its ray more than 15 degrees off both
  box axes, else 0); a row draws through its quality level's quantiles of the two nearest range bins, mixed
  linearly in range between the bins' centres (:func:`dft_bench.detections.fit.row_quantiles`), so a track's
  errors do not jump where it crosses a bin edge. They are joined by a Gaussian scale-mixture copula:
  latent normals with the ``correlation`` of the normal scores, all multiplied by a common
  ``exp(scale_sigma q)`` (q a latent normal with ``scale_memory``: a hard frame is off in every component),
  mapped to uniforms by the mixture's own CDF. Each latent has a ``memory`` ``(w, rho_slow, rho_fast)``: the
  sum of a slow and a fast AR(1) process with variances w and 1 - w, so its lag-k correlation is
  ``w rho_slow^k + (1 - w) rho_fast^k``; the components' innovations are correlated so that each keeps its
  own memory and one frame's components have ``correlation`` (:mod:`dft_bench.detections.latent`). Heading
  flips are a Markov chain (``flip_start`` [range], ``flip_stay``).
- ``score``: true-detection scores as quantiles per quality bin on the detector's own scale, with a memory.
- ``fp``: false positives as short tracks: births per labelled object-frame by the object's type within
  ``anchor_radius`` of it (``birth_per_object``, ``birth_default`` for other types), free births per frame
  (``birth_free``); ``lifetime`` probabilities of 1, 2, ... frames; anchored offset (distance and bearing
  relative to the anchor's heading, yaw offset) quantiles, per anchor type in ``offset_by_type`` for the
  types with enough samples, pooled over the others; free placement range / azimuth quantiles; size and
  (anchored) yaw-offset quantiles; per-frame ``jitter`` (m); score quantiles by lifetime (1, 2-3, >= 4).

Quantile tables share :data:`QUANTILE_LEVELS`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, get_type_hints

from dft_data.atomic import write_text
from dft_data.errors import DftInputError

MODEL_VERSION = 2
QUANTILE_LEVELS = (
    0.002,
    0.01,
    0.025,
    0.05,
    0.1,
    0.2,
    0.3,
    0.4,
    0.5,
    0.6,
    0.7,
    0.8,
    0.9,
    0.95,
    0.975,
    0.99,
    0.998,
)
ERROR_COMPONENTS = ("near", "tangential", "dz", "log_l", "log_w", "log_h", "yaw")
LIFETIME_BINS = ((1, 1), (2, 3), (4, 10**6))


def lifetime_bin(life: int) -> int:
    """Index of the :data:`LIFETIME_BINS` bin holding a false-positive track's lifetime (frames, >= 1)."""
    return next(i for i, (lo, hi) in enumerate(LIFETIME_BINS) if lo <= life <= hi)

Table = tuple[Any, ...]


@dataclass(frozen=True)
class DetectChain:
    """Detected / missed chain of the labelled tracks (tables [range][occlusion][truncated])."""

    p_first: Table
    p_stay: Table
    p_recover: Table
    recover_age_factor: Table
    miss_age_factor: Table
    end_loss_factor: Table
    end_hit_factor: Table
    detectability_sigma: Table
    p_hidden: Table
    points_edges: Table
    points_factor: Table
    max_forward: float


@dataclass(frozen=True)
class NeighbourChain:
    """The chain of the neighbour types' tracks (scalars)."""

    types: Table
    p_first: float
    p_stay: float
    p_recover: float


@dataclass(frozen=True)
class ErrorModel:
    """Quantiles [quality bin][component][level] of :data:`ERROR_COMPONENTS`, their correlation (7, 7), memory
    per component, flips."""

    quantiles: Table
    correlation: Table
    memory: Table
    scale_sigma: float
    scale_memory: Table
    flip_start: Table
    flip_stay: float


@dataclass(frozen=True)
class ScoreModel:
    """Scores: quantiles [bin][level] (quality bins for true detections, lifetime bins for false ones) and
    the memory ``(w, rho_slow, rho_fast)`` of a track's scores."""

    quantiles: Table
    memory: Table


@dataclass(frozen=True)
class AnchorOffset:
    """Quantiles of anchored false positives' offsets to anchors of one type: distance (m), |bearing| to the
    anchor's heading (rad), yaw offset (rad)."""

    distance: Table
    bearing: Table
    yaw: Table


@dataclass(frozen=True)
class FalsePositiveModel:
    """False-positive tracks (module docstring)."""

    anchor_radius: float
    birth_per_object: dict[str, float]
    birth_default: float
    birth_free: float
    lifetime: Table
    offset_distance: Table
    offset_bearing: Table
    free_range: Table
    free_azimuth: Table
    size: Table
    yaw_offset: Table
    offset_by_type: dict[str, AnchorOffset]
    jitter: float
    score: ScoreModel


@dataclass(frozen=True)
class ClassModel:
    """Everything about one detected class; ``range_edges`` are the lower edges (m) of the range bins."""

    range_edges: Table
    detect: DetectChain
    neighbour: NeighbourChain
    errors: ErrorModel
    score: ScoreModel
    fp: FalsePositiveModel


@dataclass(frozen=True)
class DetectorModel:
    """A fitted detector: per-class models plus where they came from (inputs, sequences, counts, command)."""

    classes: dict[str, ClassModel]
    provenance: dict[str, Any]
    version: int = MODEL_VERSION


def _tuples(x: Any) -> Any:
    if isinstance(x, list | tuple):
        return tuple(_tuples(v) for v in x)
    return x


def _build(cls: type, data: Any, where: str) -> Any:
    """Instance of dataclass ``cls`` from JSON data; ValueError naming ``where`` when it does not fit."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object")
    hints = get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key {unknown[0]!r}")
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        if f.name not in data:
            if f.name == "version":
                continue
            raise ValueError(f"{where}: missing key {f.name!r}")
        kwargs[f.name] = _value(hints[f.name], data[f.name], f"{where}.{f.name}")
    return cls(**kwargs)


def _value(hint: Any, v: Any, where: str) -> Any:
    if is_dataclass(hint):
        return _build(hint, v, where)  # type: ignore[arg-type]
    if hint is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(f"{where}: expected a number")
        return float(v)
    if hint is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{where}: expected an integer")
        return v
    if hint == dict[str, ClassModel]:
        if not isinstance(v, dict) or not v:
            raise ValueError(f"{where}: expected an object of classes")
        return {str(k): _build(ClassModel, c, f"{where}.{k}") for k, c in v.items()}
    if hint == dict[str, AnchorOffset]:
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected an object")
        return {str(k): _build(AnchorOffset, x, f"{where}.{k}") for k, x in v.items()}
    if hint == dict[str, float]:
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected an object")
        return {str(k): _value(float, x, f"{where}.{k}") for k, x in v.items()}
    if hint == dict[str, Any]:
        if not isinstance(v, dict):
            raise ValueError(f"{where}: expected an object")
        return v
    if not isinstance(v, list | tuple):
        raise ValueError(f"{where}: expected a list")
    return _tuples(v)


def model_to_dict(model: DetectorModel) -> dict[str, Any]:
    """The JSON object of a model (version first)."""
    d = asdict(model)
    return {"version": d.pop("version"), **d}


def model_from_dict(data: Any) -> DetectorModel:
    """A model from its JSON object; ValueError when its version is not this one's (checked first: an older
    model's keys differ) or a key is missing, unknown or of the wrong kind."""
    version = data.get("version", MODEL_VERSION) if isinstance(data, dict) else MODEL_VERSION
    if version != MODEL_VERSION:
        raise ValueError(f"model version {version}, this dft reads version {MODEL_VERSION}")
    return _build(DetectorModel, data, "model")


def _dumps(x: Any, indent: int = 0) -> str:
    """JSON with objects indented and each list of numbers on one line (small and readable)."""
    pad, inner = " " * indent, " " * (indent + 1)
    if isinstance(x, dict) and x:
        items = [f"{inner}{json.dumps(str(k))}: {_dumps(v, indent + 1)}" for k, v in x.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(x, list | tuple) and x and any(isinstance(v, dict | list | tuple) for v in x):
        return "[\n" + ",\n".join(inner + _dumps(v, indent + 1) for v in x) + f"\n{pad}]"
    return json.dumps(list(x) if isinstance(x, tuple) else x)


def save_model(model: DetectorModel, path: str | Path) -> None:
    """Write the model as JSON (lists of numbers one a line), atomically."""
    write_text(path, _dumps(model_to_dict(model)) + "\n")


def load_model(path: str | Path) -> DetectorModel:
    """Read a model JSON; a file that is missing, not JSON or not a model raises :class:`DftInputError`."""
    path = Path(path)
    if not path.is_file():
        raise DftInputError(path, "detector model file missing")
    try:
        return model_from_dict(json.loads(path.read_text(encoding="utf-8")))
    except json.JSONDecodeError as e:
        raise DftInputError(path, f"not JSON: {e.msg}", e.lineno) from None
    except ValueError as e:
        raise DftInputError(path, f"not a detector model: {e}") from None


#: The bundled model's file name under ``dft_bench/detections/models``.
BUNDLED_MODEL = "pointrcnn_kitti.json"


def bundled_model_path() -> Path:
    """Path of the bundled model (fitted to PointRCNN on KITTI; see its COMMAND.md)."""
    return Path(str(resources.files("dft_bench.detections") / "models" / BUNDLED_MODEL))


def bundled_model() -> DetectorModel:
    """The bundled model."""
    return load_model(bundled_model_path())
