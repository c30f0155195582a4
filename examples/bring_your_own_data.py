"""Bring your own plant logs: turn a CSV export into a validated hoflon dataset file.

Your historian export has one row per sample and its own column names. hoflon needs the plant's
columns (see ``hoflon_cli.plants.get_plant("poly").spec.columns``) in scaled units, one
block of rows per run with steps 0, 1, 2, ... Map your names, scale with the plant's signal spec,
validate, and write Parquet; then train on the file directly:

    python examples/bring_your_own_data.py my_logs.csv my_data.parquet
    hoflon train-critic --plant poly --dataset my_data.parquet

Run it without arguments to see it work on a made-up CSV written from the simulator.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pandas as pd

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.data.io import read_dataset, validate_dataset, write_dataset
from hoflon_cli.errors import DatasetError
from hoflon_cli.plants import get_plant

# Historian tag -> hoflon column, for the values your historian stores in physical units.
RENAME = {"batch": "run_id", "sample": "step", "polymer_kg_m3": "P", "reactor_K": "T"}


def convert(csv_path: Path, out_path: Path, plant: str = "poly") -> pd.DataFrame:
    """Read a historian CSV, map and scale its columns, validate, and write a dataset file."""
    spec = get_plant(plant).spec
    frame = pd.read_csv(csv_path).rename(columns=RENAME)
    for name in ("P", "T"):  # physical -> scaled, using the one source of truth
        if name in frame:
            frame[name] = spec.signal(name).to_scaled(frame[name].to_numpy())
    frame = validate_dataset(frame, spec, source=str(csv_path))
    write_dataset(frame, {"plant": spec.id, "source": str(csv_path)}, out_path)
    return frame


def _demo_csv(directory: Path) -> Path:
    """A CSV as a historian might export it, made from 3 simulated runs."""
    plant = get_plant("poly")
    spec = plant.spec
    frame = generate_dataset(plant, 3, seed=11).frame
    for name in ("P", "T"):
        frame[name] = spec.signal(name).to_physical(frame[name].to_numpy())
    frame = frame.rename(columns={v: k for k, v in RENAME.items()})
    path = directory / "historian.csv"
    frame.to_csv(path, index=False)
    return path


def main(argv: list[str]) -> int:
    if len(argv) == 2:
        csv_path, out_path = Path(argv[0]), Path(argv[1])
    else:
        tmp = Path(tempfile.mkdtemp())
        csv_path, out_path = _demo_csv(tmp), tmp / "my_data.parquet"
    try:
        frame = convert(csv_path, out_path)
        read_dataset(out_path, get_plant("poly").spec)  # what `hoflon train-* --dataset` does
    except DatasetError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {out_path}: {frame['run_id'].nunique()} runs, {len(frame)} rows")
    print(f"next: hoflon train-critic --plant poly --dataset {out_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
