"""The AAE's lean scoring passes against the torch modules, and the ``weights.npz`` file.

Models are fitted for a few epochs on the fake datasets (both variants, both plants' feature
counts), except where a saved artifact is needed: then the toy store's models are copied.
"""

from __future__ import annotations

import io
import json
import pickle
import shutil
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from hoflon_cli.errors import ArtifactError
from hoflon_cli.learn.aae import AAEConfig, AdversarialAutoencoder
from hoflon_cli.learn.aae_scoring import WEIGHTS_FILE, expected_shapes, read_weights, write_weights
from hoflon_cli.plants import POLY

ROW_COUNTS = (1, 7, 8, 300)
TOLERANCE = 2e-6
"""Largest difference allowed between the passes on [−1, 1]-scaled outputs (float32 rounding)."""


def _config(variant: str) -> AAEConfig:
    config = AAEConfig(epochs=3, batch_size=64, learning_rate=1e-3, disc_learning_rate=1e-3)
    return replace(config, variant=variant, adam_beta1=0.5) if variant == "paper" else config


@pytest.fixture(scope="module")
def fitted(fake_frame: Any, fake_specs: Any) -> dict[tuple[str, str], tuple[Any, np.ndarray]]:
    """(model, 300 raw rows) by (variant, plant): poly's 9 features and the paper's 14."""
    models = {}
    for plant in ("poly", "paper"):
        spec = fake_specs[plant]
        frame = fake_frame(plant, n_runs=8, n_steps=40)
        X = frame[list(spec.aae_features)].to_numpy()
        for variant in ("code", "paper"):
            model = AdversarialAutoencoder(spec.aae_features, spec.id, _config(variant), 0)
            models[variant, plant] = (model.fit(X[:240]).with_scoring("numpy"), X[:300])
    return models


CASES = [(variant, plant) for variant in ("code", "paper") for plant in ("poly", "paper")]


def _modules(model: Any, rows: np.ndarray) -> dict[str, np.ndarray]:
    """What the model scored before the lean passes: scikit-learn's scaler, the modules."""
    import torch

    scaled = model.scaler_.transform(rows)
    with torch.inference_mode():
        inputs = torch.from_numpy(scaled.astype(np.float32))
        codes = model.networks_["encoder"](inputs)
        recon = model.networks_["decoder"](codes).numpy().astype(np.float64)
    raw = model.scaler_.inverse_transform(recon)
    return {
        "scaled": np.mean((recon - scaled) ** 2, axis=1),
        "raw": np.mean((raw - rows) ** 2, axis=1),
        "codes": codes.numpy().astype(np.float64),
        "reconstruction": raw,
        "scaled_reconstruction": recon,
    }


@pytest.mark.parametrize(("variant", "plant"), CASES)
def test_the_torch_pass_is_the_modules_bit_for_bit(variant: str, plant: str, fitted) -> None:
    model, X = fitted[variant, plant]
    torch_model = model.with_scoring("torch")
    for n in ROW_COUNTS:
        rows = X[:n]
        reference = _modules(model, rows)
        for space in ("scaled", "raw"):
            np.testing.assert_array_equal(
                torch_model.reconstruction_error(rows, space), reference[space]
            )
        np.testing.assert_array_equal(torch_model.encode(rows), reference["codes"])
        np.testing.assert_array_equal(torch_model.reconstruct(rows), reference["reconstruction"])
    # the scaling is scikit-learn's arithmetic, exactly
    np.testing.assert_array_equal(model.lean_.scale_rows(X), model.scaler_.transform(X))
    recon = reference["scaled_reconstruction"]
    np.testing.assert_array_equal(
        model.lean_.unscale_rows(recon), model.scaler_.inverse_transform(recon)
    )


@pytest.mark.parametrize(("variant", "plant"), CASES)
def test_the_numpy_pass_equals_the_modules_to_float32_rounding(
    variant: str, plant: str, fitted
) -> None:
    model, X = fitted[variant, plant]
    assert model.scoring == "numpy"
    if variant == "paper":  # trained batch-norm statistics, not the initial (0, 1)
        assert model.lean_.encoder[1].kind == "scale"
        assert not np.allclose(model.networks_["encoder"][1].running_var.numpy(), 1.0)
    raw_tolerance = TOLERANCE / model.lean_.scale.min()
    for n in ROW_COUNTS:
        rows = X[:n]
        reference = _modules(model, rows)
        _, _, recon = model._scaled_reconstruction(rows)
        assert np.abs(recon - reference["scaled_reconstruction"]).max() <= TOLERANCE
        assert np.abs(model.encode(rows) - reference["codes"]).max() <= 4 * TOLERANCE
        assert np.abs(model.reconstruct(rows) - reference["reconstruction"]).max() <= raw_tolerance
        for space in ("scaled", "raw"):
            np.testing.assert_allclose(
                model.reconstruction_error(rows, space), reference[space], rtol=1e-4, atol=1e-9
            )


@pytest.mark.parametrize(("variant", "plant"), CASES)
def test_a_rows_value_does_not_depend_on_the_rows_beside_it(
    variant: str, plant: str, fitted
) -> None:
    model, X = fitted[variant, plant]
    whole = model.reconstruction_error(X, "scaled")
    codes = model.encode(X)
    alone = np.concatenate([model.reconstruction_error(X[i : i + 1], "scaled") for i in range(9)])
    np.testing.assert_array_equal(alone, whole[:9])
    for start, n in [(0, 2), (3, 7), (5, 8), (1, 129), (10, 257), (0, 300)]:
        block = slice(start, start + n)
        np.testing.assert_array_equal(model.reconstruction_error(X[block], "scaled"), whole[block])
        np.testing.assert_array_equal(model.encode(X[block]), codes[block])
    assert model.reconstruction_error(X[:0]).shape == (0,)


def test_weights_file_is_deterministic_and_loads_without_pickles(fitted, tmp_path: Path) -> None:
    model, X = fitted["paper", "poly"]
    first, second = model.save(tmp_path / "a"), model.save(tmp_path / "b")
    assert (tmp_path / "a" / WEIGHTS_FILE) in first and (tmp_path / "b" / WEIGHTS_FILE) in second
    assert (tmp_path / "a" / WEIGHTS_FILE).read_bytes() == (
        tmp_path / "b" / WEIGHTS_FILE
    ).read_bytes()
    arrays = read_weights(tmp_path / "a" / WEIGHTS_FILE)
    assert {k: v.shape for k, v in arrays.items()} == expected_shapes(model.architecture_)
    assert all(v.dtype == np.float32 for v in arrays.values())
    loaded = AdversarialAutoencoder.load(tmp_path / "a", scoring="numpy")
    assert loaded._networks is None  # model.pt is not read for NumPy scoring
    np.testing.assert_array_equal(loaded.reconstruction_error(X), model.reconstruction_error(X))
    # the torch networks are read on demand and score as the fitted model's
    torch_model = loaded.with_scoring("torch")
    np.testing.assert_array_equal(
        torch_model.reconstruction_error(X), model.with_scoring("torch").reconstruction_error(X)
    )


@pytest.fixture
def saved(toy_store: Path, tmp_path: Path) -> Path:
    """A writable copy of the toy store's poly AAE."""
    return Path(shutil.copytree(toy_store / POLY.id / "aae" / "v0001", tmp_path / "aae"))


def test_an_artifact_without_weights_npz_takes_the_weights_from_model_pt(
    saved: Path, toy: Any
) -> None:
    X = toy["poly"].frame[list(toy["poly"].aae.features)].to_numpy()
    with_npz = AdversarialAutoencoder.load(saved, scoring="numpy").reconstruction_error(X)
    (saved / WEIGHTS_FILE).unlink()
    older = AdversarialAutoencoder.load(saved, plant=POLY.id, scoring="numpy")
    assert older.scoring == "numpy" and older._networks is not None
    np.testing.assert_array_equal(older.reconstruction_error(X), with_npz)


def test_the_controller_side_does_not_import_torch(saved: Path, toy: Any) -> None:
    rows = toy["poly"].frame[list(toy["poly"].aae.features)].to_numpy()[:5]
    script = (
        "import sys, numpy as np\n"
        "from hoflon_cli.learn.aae import AdversarialAutoencoder\n"
        f"aae = AdversarialAutoencoder.load({str(saved)!r}, scoring='numpy')\n"
        f"print(aae.reconstruction_error(np.array({rows.tolist()!r})).tolist())\n"
        "assert 'torch' not in sys.modules\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    printed = json.loads(done.stdout.strip())
    lean = toy["poly"].aae.with_scoring("numpy")
    np.testing.assert_array_equal(printed, lean.reconstruction_error(rows))


def test_damaged_weights_are_one_line_errors(saved: Path) -> None:
    (saved / "model.pt").write_bytes(b"not a model")
    model = AdversarialAutoencoder.load(saved, scoring="numpy")  # model.pt is not read ...
    with pytest.raises(ArtifactError, match="not a readable torch state_dict"):
        model.networks_  # noqa: B018 - ... until the networks are needed
    with pytest.raises(ArtifactError, match="not a readable torch state_dict"):
        AdversarialAutoencoder.load(saved)  # the default, torch, reads it
    arrays = read_weights(saved / WEIGHTS_FILE)
    arrays["encoder.0.weight"] = arrays["encoder.0.weight"][:, :-1]
    write_weights(saved / WEIGHTS_FILE, arrays)
    with pytest.raises(ArtifactError, match="does not match the architecture"):
        AdversarialAutoencoder.load(saved, scoring="numpy")
    arrays["encoder.0.weight"] = arrays["encoder.0.weight"].astype(np.float64)
    write_weights(saved / WEIGHTS_FILE, arrays)
    with pytest.raises(ArtifactError, match="does not match the architecture"):
        AdversarialAutoencoder.load(saved, scoring="numpy")


def test_a_pickle_in_the_weights_file_is_never_executed(saved: Path, tmp_path: Path) -> None:
    marker = tmp_path / "UNPICKLED"

    class Payload:
        def __reduce__(self):  # noqa: ANN204
            return (Path.mkdir, (marker,))

    buffer = io.BytesIO()
    np.save(buffer, np.array([Payload()], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(saved / WEIGHTS_FILE, "w") as archive:
        archive.writestr("encoder.0.weight.npy", buffer.getvalue())
    with pytest.raises(ArtifactError, match="not a readable weights file"):
        AdversarialAutoencoder.load(saved, scoring="numpy")
    assert not marker.exists()


def test_a_loaded_model_travels_without_its_torch_networks(saved: Path, toy: Any) -> None:
    model = AdversarialAutoencoder.load(saved, scoring="numpy")
    model.networks_  # noqa: B018 - read them: they still stay behind
    twin = pickle.loads(pickle.dumps(model))
    assert twin._networks is None
    X = toy["poly"].frame[list(model.features)]
    assert isinstance(X, pd.DataFrame)
    np.testing.assert_array_equal(twin.reconstruction_error(X), model.reconstruction_error(X))
    with pytest.raises(ValueError, match="scoring"):
        model.with_scoring("onnx")  # type: ignore[arg-type]
