"""The inference runner: bundled weights load and run on CPU, outputs have the documented shapes,
and `import dft_bench` works without torch."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dft_bench.model.api import bundled_paths, load_bundled_model, load_model  # noqa: E402
from dft_data.errors import DftInputError  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def _scan(rng: np.random.Generator, n: int, shift: float) -> np.ndarray:
    xyz = np.c_[rng.uniform(0, 50, n) + shift, rng.uniform(-20, 20, n), rng.uniform(-1.8, 0.5, n)]
    return np.c_[xyz, rng.uniform(0, 1, n)].astype(np.float32)


def test_bundled_weights_are_shipped_with_their_config_and_command() -> None:
    weights, config = bundled_paths()
    assert weights.is_file() and config.is_file()
    assert weights.stat().st_size < 5_000_000
    assert (weights.parent / "COMMAND.md").is_file()
    json.loads(config.read_text())


def test_bundled_model_runs_on_cpu() -> None:
    runner = load_bundled_model()
    rng = np.random.default_rng(0)
    p1, p2 = _scan(rng, 30_000, 0.0), _scan(rng, 28_000, -0.5)
    p1[:100, 0] = -10.0  # points outside the model's range still get a flow
    flow = runner.flow(p1, p2)
    assert flow.shape == (30_000, 3) and flow.dtype == np.float32 and np.isfinite(flow).all()
    boxes, scores, classes = runner.detect(p1)
    assert boxes.shape == (len(scores), 7) and len(classes) == len(scores)
    assert set(classes) <= {"Car", "Pedestrian", "Cyclist"}
    assert np.all((scores >= 0) & (scores <= 1))
    d1, d2, flow2 = runner.detect_and_flow(p1, p2)
    np.testing.assert_array_equal(flow, flow2)  # deterministic, and served from the encoding cache
    np.testing.assert_array_equal(d1.boxes, boxes)
    idx = np.array([5, 0, 29_999, 17, 5])
    np.testing.assert_allclose(runner.flow_at(p1, p2, idx), flow[idx], rtol=0, atol=1e-6)
    ro = p1.copy()
    ro.flags.writeable = False  # read-only memory-mapped scans are accepted
    np.testing.assert_array_equal(runner.flow(ro, p2), flow)


def test_runner_rejects_bad_shapes_and_files(tmp_path: Path) -> None:
    runner = load_bundled_model()
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        runner.detect(np.zeros((10, 3), np.float32))
    weights, config = bundled_paths()
    bad = tmp_path / "w.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DftInputError, match="cannot read weights"):
        load_model(bad, config)


def test_import_dft_bench_without_torch() -> None:
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "import dft_bench, dft_bench.model, dft_bench.model.config\n"
        "import dft_bench.trackers, dft_cli.main\n"
        "assert 'torch' not in sys.modules\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from dft_data.synth.config import SynthConfig
    from dft_data.synth.writer import synthesize

    return synthesize(tmp_path_factory.mktemp("model") / "root", SynthConfig(n_seqs=1, n_frames=2), seed=5)


def test_cli_model_eval_on_a_synthetic_pair(tiny_root: Path, tmp_path: Path) -> None:
    from dft_cli.main import app
    from typer.testing import CliRunner

    out = tmp_path / "scores.json"
    result = CliRunner().invoke(app, ["model-eval", str(tiny_root), "--seqs", "0", "--json", str(out)])
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    assert scores["pairs"] == 1 and scores["inbox_points"] > 0
    assert scores["epe3d_inbox_model_m"] >= 0 and scores["epe3d_inbox_icp_m"] >= 0
    assert set(scores["ap_r40_percent"]) == {"Car", "Pedestrian", "Cyclist"}
    bad = CliRunner().invoke(app, ["model-eval", str(tiny_root), "--seqs", "7"])
    assert bad.exit_code == 2 and "0007" in bad.output


def test_cli_model_eval_defaults_to_the_configs_val_sequences(tiny_root: Path) -> None:
    from dft_cli.main import app
    from typer.testing import CliRunner

    # the bundled config validates on 0010-0011, which this one-sequence root lacks
    result = CliRunner().invoke(app, ["model-eval", str(tiny_root)])
    assert result.exit_code == 2 and "0010" in result.output
