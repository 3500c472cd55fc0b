"""The benchmark scripts run (at a tiny size: no timing is asserted) and print their tables."""

from __future__ import annotations

import runpy
import subprocess
import sys
from pathlib import Path

import pytest
import torch

BENCHMARKS = Path("examples/benchmarks")
DRIVER = runpy.run_path(str(BENCHMARKS / "benchmark.py"))
#: The tiny run of each measurement script, as ``benchmark.py --quick`` runs it.
QUICK = {name: run.tiny for name, run in DRIVER["RUNS"].items()}


def script(name: str) -> dict:
    return runpy.run_path(str(BENCHMARKS / f"{name}.py"))


def test_the_driver_runs_every_measurement_script(capsys):
    """benchmark.py lists every script of the folder, each with the arguments of its page
    section; all but the GPU check, which runs where there is a GPU."""
    DRIVER["main"](["--list"])
    listed = capsys.readouterr().out.splitlines()
    scripts = {path.stem for path in BENCHMARKS.glob("*.py") if not path.stem.startswith("_")} - {"benchmark",
                                                                                                  "cuda_check"}
    assert scripts == set(QUICK) and len(listed) == len(QUICK)
    assert "python examples/benchmarks/benchmark_render.py --sizes 128 256 1024 --batches 1 8 --repeats 9" in listed
    assert all(Path(line.split()[1]).is_file() for line in listed)


def test_the_driver_writes_its_sections_into_the_page(tmp_path):
    """Each run becomes a section (command, date, machine, output) in a fresh process; a rerun
    of one run replaces its own section and keeps the others."""
    page = tmp_path / "benchmarks.md"
    command = [sys.executable, str(BENCHMARKS / "benchmark.py"), "--quick", "--output", str(page), "--only"]
    subprocess.run([*command, "extreme_grid", "specular_precision"], capture_output=True, text=True, check=True)
    first = page.read_text()
    assert first.startswith("# Benchmarks")
    assert "python examples/benchmarks/extreme_grid.py --coarse" in first and "| float16 |" in first
    assert "torch " in first and "onnxruntime " in first and " cores" in first
    assert first.index("<!-- run: specular_precision -->") < first.index("<!-- run: extreme_grid -->")  # page order
    grid = first[first.index("<!-- run: extreme_grid -->"):]
    page.write_text(first.replace("| float16 |", "| stale |"))
    subprocess.run([*command, "specular_precision"], capture_output=True, text=True, check=True)
    second = page.read_text()
    assert "| stale |" in second and second.count("<!-- run: specular_precision -->") == 1
    assert second[second.index("<!-- run: extreme_grid -->"):] == grid.replace("| float16 |", "| stale |")


#: What each script's tiny run must print (its tables' rows and headers).
PRINTS = {
    "benchmark_relight": ["| 16 point |", "diffuse-only directional time ratio", "| png |"],
    "benchmark_onnx": ["| 16 | 1 |", "onnxruntime / C"],
    "benchmark_render": ["| 1280 | 16 | 1 |", "brute force"],
    "memory_bounds": ["| render 32x32", "| relight 3 x 16x16, batch 2, workers 1 |"],
    "benchmark_specular": ["| exact, shared 32 (squaring) |", "| lyon16, map |"],
    "benchmark_startup": ["| `import torchphong` / `import torch` |", "imported by `import torchphong` among"],
    "benchmark_textures": ["| torchphong |", "three 64x64 textures"],
    "benchmark_throughput": ["| 16x16 | npy | no |", "Where a default job's time goes", "| reading and checking |"],
    "benchmark_loops": ["| `tp.render`, 80 faces |", "| `tp.relight`, 4 lights |", "default: ready after"],
    "benchmark_antialias": ["| sphere (silhouette) |", "| antialiasing, forward |", "difference per pixel",
                            "| torchphong antialiased ms |"],
}


@pytest.mark.parametrize("name", sorted(PRINTS))
def test_script_prints_its_tables_at_a_tiny_size(name, capsys, monkeypatch):
    """The script runs at its tiny size and prints every table (no timing is asserted; the node
    counts and the float16 model of the onnxruntime benchmark are the export tests' subject).
    The rendering benchmark's frames run eagerly here: its timed processes would otherwise
    compile their kernels, for numbers a tiny run does not keep."""
    if name == "benchmark_render":
        monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    script(name)["main"](QUICK[name])
    out = capsys.readouterr().out
    for expected in PRINTS[name]:
        assert out.count(expected) == 1, expected


def test_specular_precision_smoke(capsys, monkeypatch):
    namespace = script("specular_precision")
    monkeypatch.setitem(namespace["main"].__globals__, "highlight_cases",
                        lambda alpha, count, generator: namespace["highlight_cases"](alpha, 1000, generator))
    namespace["main"]()
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| 1e+06")]
    assert len(rows) == 1


def test_speed_accuracy_smoke(capsys):
    """The speed/accuracy sweep runs tiny, and its Pareto front is non-dominated."""
    namespace = script("speed_accuracy")
    rows = namespace["main"](QUICK["speed_accuracy"])
    assert len(rows) == 3 * 2 * 2 and "Pareto front" in capsys.readouterr().out
    front = namespace["pareto"](rows)
    for row in rows:  # every configuration is matched or beaten on both axes by the front
        assert any(f["seconds"] <= row["seconds"] and f["interior_max"] <= row["interior_max"] for f in front)
    assert [f["seconds"] for f in front] == sorted(f["seconds"] for f in front)
    assert [f["interior_max"] for f in front] == sorted((f["interior_max"] for f in front), reverse=True)


def test_scaling_smoke(capsys):
    namespace = script("scaling")
    series = namespace["main"](QUICK["scaling"])
    assert len(series) == 4 and all(len(points) == 2 for points in series.values())
    assert "shading vs lights" in capsys.readouterr().out


def test_extreme_grid_smoke(capsys):
    rows = script("extreme_grid")["main"](QUICK["extreme_grid"])
    assert "| float16 | 80 |" in capsys.readouterr().out
    measured = [m for pairs in rows.values() for _, m in pairs]
    assert len(measured) == 320 and all(m.gradients_finite for m in measured)
    assert all(m.outputs_finite and m.bound_used <= 1 for m in measured if m.holds_the_answer)


def test_the_c_loop_leaves_the_process_floating_point_state_alone():
    """Loading the -ffast-math C loop must not switch denormals off for the whole process."""
    build = script("_c_loop")["build"]
    build()
    assert torch.tensor(1e-40, dtype=torch.float32).item() != 0.0  # a denormal survives
    assert 5e-324 > 0.0 and 2.2250738585072014e-308 / 2 != 0.0


def test_the_cuda_check_runs_its_table_on_the_cpu(capsys, monkeypatch):
    """The GPU check's timings and syncs, with the CPU standing in for the GPU (its tests are
    skipped here: without CUDA, ``-k cuda`` selects only skipped ones; CUDA's own report of
    its synchronisations is "-" on the CPU); without CUDA, asked
    for CUDA, it says so and exits 2."""
    monkeypatch.setenv("TORCHPHONG_COMPILE", "0")
    main = script("cuda_check")["main"]
    assert main(["--device", "cpu", "--size", "16", "--repeats", "1", "--no-tests"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith(("| render", "| relight",
                                                                                       "| antialiased"))]
    cells = [[cell.strip() for cell in row.strip(" |").split("|")] for row in rows]
    assert len(rows) == 3 and all(int(syncs) > 0 and reported == "-" for *_, syncs, reported in cells)
    if not torch.cuda.is_available():
        assert main(["--no-tests"]) == 2
        assert "no CUDA device" in capsys.readouterr().err
