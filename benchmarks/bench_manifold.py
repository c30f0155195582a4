"""φ_lat per call: the torch modules (the former path) vs the lean passes, with the max difference.

Prints one JSON object on stdout. For each plant and AAE variant it times
``reconstruction_error`` on 1, 8, 300 and 3 000 dataset rows (median of repeated calls, torch on
one thread as the controller runs it) for three passes, in the same run:

- ``modules``: what hoflon scored with before the lean passes: scikit-learn's scaler and the
  ``nn.Module`` forward pass;
- ``torch``: the modules' kernels called directly (``aae_scoring.TorchPass``);
- ``numpy``: NumPy float32 (``aae_scoring.ManifoldPass``), no torch at all.

It also reports, against ``modules``, the largest absolute difference of the scaled
reconstruction and the largest relative difference of φ_lat in both spaces over all the rows
(``torch`` must show 0), and whether a row's φ_lat depends on the rows sharing its call.

Without ``--store`` both variants are trained here for a few epochs on a generated 20-run
dataset; with ``--store`` the store's v1 AAE (its dataset's rows) is measured, plus a paper
variant trained for a few epochs on that dataset.

Usage:
    .venv/bin/python benchmarks/bench_manifold.py
    .venv/bin/python benchmarks/bench_manifold.py --store /tmp/new_store --plant poly
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main"]

ROWS = (1, 8, 300, 3000)


def _modules_phi(model: Any, rows: np.ndarray, space: str) -> np.ndarray:
    """φ_lat as hoflon computed it before the lean passes (scikit-learn scaler, modules)."""
    import torch

    scaled = model.scaler_.transform(rows)
    with torch.inference_mode():
        inputs = torch.from_numpy(scaled.astype(np.float32))
        recon = model.networks_["decoder"](model.networks_["encoder"](inputs))
    recon = recon.numpy().astype(np.float64)
    if space == "scaled":
        return np.mean((recon - scaled) ** 2, axis=1)
    return np.mean((model.scaler_.inverse_transform(recon) - rows) ** 2, axis=1)


def _median_us(call: Any, n_rows: int) -> float:
    call()
    repeats = 200 if n_rows <= 300 else 40
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return float(np.median(times) * 1e6)


def _measure(model: Any, rows: np.ndarray, space: str) -> dict[str, Any]:
    torch_phi = model.with_scoring("torch").reconstruction_error
    numpy_phi = model.with_scoring("numpy").reconstruction_error
    passes = {
        "modules": lambda r: _modules_phi(model, r, space),
        "torch": lambda r: torch_phi(r, space),
        "numpy": lambda r: numpy_phi(r, space),
    }
    timings: dict[str, dict[str, float]] = {}
    for n in ROWS:
        block = rows[:n]
        timings[str(n)] = {
            name: _median_us(lambda f=f, b=block: f(b), n) for name, f in passes.items()
        }
        timings[str(n)]["modules_over_numpy"] = (
            timings[str(n)]["modules"] / timings[str(n)]["numpy"]
        )
    differences: dict[str, Any] = {}
    reference_recon = model.with_scoring("torch")._scaled_reconstruction(rows)[2]
    for name in ("torch", "numpy"):
        scorer = model.with_scoring(name)
        recon = scorer._scaled_reconstruction(rows)[2]
        entry: dict[str, Any] = {
            "max_abs_scaled_reconstruction": float(np.abs(recon - reference_recon).max())
        }
        for phi_space in ("scaled", "raw"):
            reference = _modules_phi(model, rows, phi_space)
            values = scorer.reconstruction_error(rows, phi_space)
            entry[f"max_abs_phi_{phi_space}"] = float(np.abs(values - reference).max())
            entry[f"max_rel_phi_{phi_space}"] = float(
                np.max(np.abs(values - reference) / np.maximum(np.abs(reference), 1e-300))
            )
        alone = np.concatenate(
            [scorer.reconstruction_error(rows[i : i + 1], space) for i in range(20)]
        )
        entry["row_alone_equals_in_batch"] = bool(
            np.array_equal(alone, scorer.reconstruction_error(rows, space)[:20])
        )
        differences[name] = entry
    return {
        "phi_space": space,
        "microseconds_per_call": timings,
        "difference_from_modules": differences,
    }


def _models(
    plant: Any, store: Path | None, epochs: int
) -> tuple[list[tuple[str, Any]], np.ndarray]:
    import pandas as pd

    from hoflon_cli.data.generate import generate_dataset
    from hoflon_cli.learn.aae import AAEConfig, AdversarialAutoencoder, train_aae

    spec = plant.spec
    quick = AAEConfig(epochs=epochs, learning_rate=1e-3, disc_learning_rate=1e-3)
    if store is not None:
        frame = pd.read_parquet(store / spec.id / "dataset" / "v0001" / "data.parquet")
        found = [
            ("code (store v1)", AdversarialAutoencoder.load(store / spec.id / "aae" / "v0001"))
        ]
    else:
        frame = generate_dataset(plant, 20, 0).frame
        found = [("code", train_aae(frame, spec, quick, 0)[0])]
    paper = replace(quick, variant="paper", adam_beta1=0.5)
    found.append((f"paper ({epochs} epochs)", train_aae(frame, spec, paper, 0)[0]))
    features = list(found[0][1].features)
    rows = frame[features].to_numpy()
    order = np.random.default_rng(0).permutation(len(rows))[: max(ROWS)]
    return found, rows[np.sort(order)]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", choices=["poly", "paper"], action="append")
    parser.add_argument("--store", type=Path, help="a store with dataset/aae v1 of the plants")
    parser.add_argument("--epochs", type=int, default=5, help="epochs of the models trained here")
    args = parser.parse_args(argv)

    import torch

    from hoflon_cli.config import load_config
    from hoflon_cli.learn.aae import AAEConfig
    from hoflon_cli.plants import get_plant

    torch.set_num_threads(1)  # as the controller scores (control.objective)
    result: dict[str, Any] = {"load_average_start": list(os.getloadavg()), "plants": {}}
    for short in args.plant or ["poly", "paper"]:
        plant = get_plant(short)
        space = load_config(AAEConfig, plant, "aae").phi_space
        models, rows = _models(plant, args.store, args.epochs)
        result["plants"][plant.spec.id] = {
            "n_features": rows.shape[1],
            **{label: _measure(model, rows, space) for label, model in models},
        }
    result["load_average_end"] = list(os.getloadavg())
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
