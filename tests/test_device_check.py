"""The prepared accelerator check (benchmarks/device_check.py) on the CPU: it trains, the loss falls,
the weights load back with ``weights_only=True`` and detect as the trained model did, and it exits 1
when a check fails."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("torch")

from helpers import SMALL_MODEL  # noqa: E402

from dft_bench.model.config import Config, TrainConfig  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "device_check.py"


def _script():  # noqa: ANN202
    spec = importlib.util.spec_from_file_location("device_check", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_device_check_runs_on_the_cpu(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "small.json"
    config.write_text(json.dumps(Config(SMALL_MODEL, TrainConfig(threads=1)).to_dict()))
    main = _script().main
    common = ["--device", "cpu", "--seqs", "1", "--frames", "3", "--config", str(config)]
    assert main([*common, "--steps", "30", "--out", str(tmp_path / "a")]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["steps"] == 30 and report["loss_falls"] and report["cpu_reload_matches"]
    assert report["loss_last_tenth"] < report["loss_first_tenth"]
    assert (tmp_path / "a" / "run_cpu" / "weights.pt").is_file()
    # a loss that must fall to nothing fails the check
    assert main([*common, "--steps", "4", "--max-ratio", "0", "--out", str(tmp_path / "b")]) == 1
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["loss_falls"] is False
