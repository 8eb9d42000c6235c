"""benchmarks/gpu_check.sh: valid bash, and every stage of its paper-preset run works on a CPU at a
tiny size (--cpu-smoke), so the first GPU it meets runs the same code."""

from __future__ import annotations

import pytest

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu_check.sh"


def test_gpu_check_is_valid_bash_and_refuses_unknown_arguments():
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True).returncode == 0
    result = subprocess.run(["bash", str(SCRIPT), "--fast"], capture_output=True, text=True)
    assert result.returncode == 2 and "unknown argument --fast" in result.stderr


@pytest.mark.slow
def test_gpu_check_cpu_smoke_runs_every_stage(tmp_path):
    env = {**os.environ, "OUT": str(tmp_path), "PYTHON": sys.executable, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(["bash", str(SCRIPT), "--cpu-smoke"], capture_output=True, text=True, env=env, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    record = json.loads((tmp_path / "gpu-check-smoke" / "gpu_check.json").read_text())
    assert record["mode"] == "cpu-smoke" and "random weights" in record["weights"]
    stages = record["stages"]
    assert list(stages) == ["data", "train", "evaluate", "export", "latency"]
    assert stages["train"]["samples_per_s"]["median"] > 0 and stages["train"]["validation"]
    assert stages["evaluate"]["frames_per_s"] > 0 and "pck10_gt" in stages["evaluate"]["metrics"]
    assert "onnx_mb" in stages["export"] or "skipped" in stages["export"]
    assert [row["batch"] for row in stages["latency"]["forward"]] == [1, 2]
