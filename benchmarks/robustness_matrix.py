"""Robustness matrix: every command against the bad inputs a user can give, via the real CLI.

Every case runs ``python -m hoflon_cli.cli.main --store S <command> ...`` in a subprocess, on a
fresh copy of a small prepared store (poly: a tagged dataset, critic, AAE, IQL, two rollouts and
a report; paper: a dataset and a critic, and with ``--base`` whatever else the base store holds).
The bad inputs: missing, extra or renamed columns, wrong dtypes, NaN and inf, empty or truncated
Parquet, non-contiguous steps and duplicated runs, the other plant's dataset or artifact, unknown
versions and tags, tampered artifact files, manifests of a newer schema or naming a path outside
the artifact, pickles in place of torch weights, bad options and config files, a store without
write permission (run as uid 65534 when root), a write that fails half-way (RLIMIT_FSIZE: the
file system refuses to grow a file past 2 KiB), and the process killed (SIGKILL) or interrupted
(SIGINT) while it writes.

A case is handled cleanly when all of these hold:

- the exit code is non-zero (SIGKILL cases: the process died of the signal);
- stderr is exactly one non-empty line and it names the problem (a case-specific phrase);
- no ``Traceback`` and no ``internal error`` anywhere in stdout or stderr;
- the store is unchanged: the listing ``store list --json`` prints (computed here with the same
  function) is the same and every file has the same bytes (lock files and the leftovers of a
  killed writer under ``.tmp/`` aside);
- once the case's deliberate damage is undone, ``store verify`` passes (the same check, here).

Usage::

    .venv/bin/python benchmarks/robustness_matrix.py [--fast] [--jobs 2] [--only train-critic,control]
        [--match tampered] [--base STORE] [--list] [--verbose]

``--fast`` runs :data:`FAST_CASES`, a representative handful per command (tests/cli/
test_robustness_matrix.py runs them on the test suite's toy store). Prints one JSON object: per
command the number of cases tried and handled cleanly and the names of the others (with what
went wrong), then the totals and the wall time; exits 1 when a case was not handled cleanly.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "Case",
    "FAST_CASES",
    "Matrix",
    "Outcome",
    "build_cases",
    "main",
    "open_matrix",
    "run_cases",
    "select",
    "summarize",
]

POLY = "polymerization-cstr"
PAPER = "paper-machine"
FSIZE_LIMIT_BYTES = 2048
"""Files may not grow past this in the 'write fails half-way' cases (manifests, Parquet, models
are all larger)."""
NOBODY = 65534
_AS_NOBODY = ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"]
COMMAND_TIMEOUT_SECONDS = 300
FULL_DISK = "too large|cannot write"
"""What a refused write must be called (the OS says 'File too large'; XGBoost and torch do not
say why, and hoflon then says 'cannot write <file>')."""

Undo = Callable[[], None]
Setup = Callable[["Env"], Undo | None]


@dataclass
class Env:
    """Where one case runs: its own copy of the prepared store, and a scratch directory."""

    store: Path
    work: Path
    inputs: Path
    """Prepared input files shared by all cases (good.parquet, paper.parquet, ...)."""


@dataclass
class Case:
    """One bad input given to one command.

    Attributes:
        command: The matrix row (top-level command, or ``store`` for the store group).
        name: Short description of the bad input.
        args: The command line after ``--store S`` (``{store}``/``{work}``/``{inputs}``
            are filled in).
        expect: A phrase (case-insensitive) the one-line message must contain; ``a|b`` accepts
            either.
        setup: Damages the store copy or writes input files; returns a function undoing it.
        mode: ``error`` (plain run), ``readonly`` (store not writable, run as uid 65534),
            ``fsize`` (files cannot grow past FSIZE_LIMIT_BYTES), ``kill`` (SIGKILL once a
            write is under way) or ``interrupt`` (SIGINT once a write is under way).
        store_arg: What ``--store`` names: the store copy (default) or a path template.
        expect_in: Where the phrase must appear: ``stderr`` or ``output`` (stdout+stderr,
            for reports like ``store verify`` that name the problem in their table).
    """

    command: str
    name: str
    args: list[str]
    expect: str = ""
    setup: Setup | None = None
    mode: str = "error"
    store_arg: str | None = None
    expect_in: str = "stderr"


@dataclass
class Outcome:
    """What happened in one case."""

    case: Case
    clean: bool
    problems: list[str] = field(default_factory=list)
    returncode: int | None = None
    stderr: str = ""
    seconds: float = 0.0
    note: str = ""


# ------------------------------------------------------------------------------ subprocesses


def _env(mpl_dir: Path | None = None) -> dict[str, str]:
    """The environment of every ``hoflon`` the matrix runs (``mpl_dir``: matplotlib's cache)."""
    env = dict(os.environ)
    env.pop("HOFLON_DEBUG", None)
    env.pop("HOFLON_STORE", None)
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    env["COLUMNS"] = "200"
    if mpl_dir is not None:
        env["MPLCONFIGDIR"] = str(mpl_dir)
    return env


def hoflon(store: str, *args: str, **popen: Any) -> subprocess.CompletedProcess[str]:
    """Run the real console script once and wait for it."""
    cmd = [sys.executable, "-m", "hoflon_cli.cli.main", "--store", store, *args]
    return subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        env=popen.pop("env", None) or _env(),
        timeout=COMMAND_TIMEOUT_SECONDS,
        **popen,
    )


def _checked(store: Path, env: dict[str, str], *args: str) -> dict[str, Any]:
    out = hoflon(str(store), "--json", *args, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"preparing the store failed: hoflon {' '.join(args)}\n{out.stderr}")
    return json.loads(out.stdout)


def _default_sigint() -> None:  # runs in the child between fork and exec
    # a shell starts background jobs with SIGINT ignored, and an ignored SIGINT is inherited;
    # Python installs its KeyboardInterrupt handler only over the default disposition
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _fsize_limit() -> None:  # runs in the child between fork and exec
    resource.setrlimit(resource.RLIMIT_FSIZE, (FSIZE_LIMIT_BYTES, FSIZE_LIMIT_BYTES))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG


# ------------------------------------------------------------------------------ the store


SMALL = ("--profile", "small")
BASE_COMMANDS: list[tuple[str, ...]] = [
    ("generate-data", "--plant", "poly", "--runs", "4", "--seed", "0", "--tag", "baseline"),
    ("train-critic", "--plant", "poly", *SMALL),
    ("train-aae", "--plant", "poly", *SMALL),
    ("train-iql", "--plant", "poly", *SMALL),
    ("generate-data", "--plant", "paper", "--runs", "3", "--seed", "0"),
    ("train-critic", "--plant", "paper", *SMALL),
]
"""What a prepared store holds before its rollouts: poly's tagged dataset and three models,
paper's dataset and critic. A ``base`` store given to :func:`prepare` must hold at least these
(the conftest toy store does)."""
BASE_ARTIFACTS = {POLY: ("dataset", "critic", "aae", "iql"), PAPER: ("dataset", "critic")}
"""The v1 artifacts :data:`BASE_COMMANDS` make (and a ``base`` store must hold)."""


def prepare(root: Path, env: dict[str, str], base: Path | None = None) -> tuple[Path, Path]:
    """Build the prepared store and input files under ``root``; returns (store, inputs).

    Without ``base`` the store is built from nothing (:data:`BASE_COMMANDS`); with it, ``base``
    is copied (it is not changed). Either way :func:`_add_rollouts` then adds the rollouts and
    the report.
    """
    import pandas as pd

    store, inputs = root / "base-store", root / "inputs"
    inputs.mkdir(parents=True)
    if base is not None:
        shutil.copytree(base, store, symlinks=True)
        missing = [
            f"{plant}/{kind}/v1"
            for plant, kinds in BASE_ARTIFACTS.items()
            for kind in kinds
            if not slot(store, plant, kind).is_dir()
        ]
        tags = store / POLY / "dataset" / "tags.json"
        if not tags.is_file() or json.loads(tags.read_text()).get("baseline") != 1:
            missing.append(f"the tag 'baseline' of {POLY}/dataset/v1")
        if missing:
            raise RuntimeError(f"the base store {base} lacks {missing}")
    else:
        for args in BASE_COMMANDS:
            _checked(store, env, *args)
    _add_rollouts(store)
    shutil.copy(slot(store, POLY, "dataset") / "data.parquet", inputs / "good.parquet")
    shutil.copy(slot(store, PAPER, "dataset") / "data.parquet", inputs / "paper.parquet")
    os.chmod(inputs / "good.parquet", 0o644)
    os.chmod(inputs / "paper.parquet", 0o644)
    frame = pd.read_parquet(inputs / "good.parquet")
    _bad_datasets(frame, inputs)
    _bad_configs(inputs)
    for path in [root, inputs, *inputs.iterdir()]:  # readable by uid 65534 in readonly cases
        os.chmod(path, 0o755 if path.is_dir() else 0o644)
    return store, inputs


def _add_rollouts(store: Path) -> None:
    """Poly rollouts v1 (PI) and v2 (HOFLON, 1 episode of 4 steps, profile small) and report v1.

    Made in this process through the jobs the commands call (no interpreter start-ups).
    """
    from hoflon_cli.jobs.control import control
    from hoflon_cli.jobs.report import report
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.plants import POLY as POLY_PLANT

    artifacts = open_store(store)
    for strategy in ("pi", "hoflon"):
        control(artifacts, POLY_PLANT, strategy, episodes=1, steps=4, profile="small")
    report(artifacts, POLY_PLANT)


def slot(store: Path, plant: str, kind: str, version: int = 1) -> Path:
    """The directory of artifact ``plant/kind/v{version}``."""
    return store / plant / kind / f"v{version:04d}"


def _bad_datasets(frame: Any, inputs: Path) -> None:
    """Write every malformed dataset file the train commands are given."""
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from hoflon_cli.data.io import write_dataset

    def save(name: str, data: pd.DataFrame, meta: dict[str, Any] | None = None) -> None:
        write_dataset(data, meta if meta is not None else {"plant": POLY}, inputs / name)

    save("missing-column.parquet", frame.drop(columns=["err_T"]))
    save("extra-column.parquet", frame.assign(operator_note=1.0))
    save("renamed-column.parquet", frame.rename(columns={"u_Tc": "u_TC"}))
    save("string-reward.parquet", frame.assign(reward=frame["reward"].astype(str)))
    save("float-step.parquet", frame.assign(step=frame["step"] + 0.5))
    save("bool-column.parquet", frame.assign(P=frame["P"] > 0))
    for label, value in (("nan", np.nan), ("inf", np.inf), ("neg-inf", -np.inf)):
        bad = frame.copy()
        bad.loc[7, "T"] = value
        save(f"{label}.parquet", bad)
    save("no-rows.parquet", frame.iloc[:0])
    save("gap.parquet", frame.drop(index=5).reset_index(drop=True))
    dup_step = frame.copy()
    dup_step.loc[3, "step"] = 2
    save("duplicated-step.parquet", dup_step)
    save(
        "duplicated-run.parquet",
        pd.concat([frame, frame[frame.run_id == 0]], ignore_index=True),
    )
    save("late-start.parquet", frame[frame.step > 0].reset_index(drop=True))
    shuffled = frame.sample(frac=1.0, random_state=0).reset_index(drop=True)
    save("shuffled.parquet", shuffled)
    save("one-run.parquet", frame[frame.run_id == 0].reset_index(drop=True))
    save("newer-schema.parquet", frame, {"plant": POLY, "schema_version": 99})
    save("other-plant-meta.parquet", frame, {"plant": PAPER})
    good = (inputs / "good.parquet").read_bytes()
    (inputs / "empty.parquet").write_bytes(b"")
    (inputs / "truncated.parquet").write_bytes(good[: len(good) // 2])
    (inputs / "csv.parquet").write_text(frame.head().to_csv())
    table = pa.Table.from_pandas(frame, preserve_index=False)
    table = table.replace_schema_metadata({b"hoflon": b"{not json"})
    pq.write_table(table, inputs / "bad-metadata.parquet")
    (inputs / "dir.parquet").mkdir()


def _bad_configs(inputs: Path) -> None:
    (inputs / "unknown-key.toml").write_text(
        "[critic]\nbogus = 1\n[aae]\nbogus = 1\n[iql]\nbogus = 1\n[control]\nbogus = 1\n"
    )
    (inputs / "wrong-type.toml").write_text(
        '[critic]\nn_estimators = "many"\n[aae]\nepochs = "many"\n[iql]\nn_outer = "many"\n'
        '[control]\nw_q = "much"\n'
    )
    (inputs / "out-of-range.toml").write_text(
        "[critic]\ngamma = 2.0\n[aae]\nepochs = -1\n[iql]\ntau = 2.0\n[control]\nphi_percentile = 0.0\n"
    )
    (inputs / "negative-weight.toml").write_text("[control]\nw_q = -1.0\n")
    (inputs / "invalid.toml").write_text("[critic\nn_estimators = 3\n")
    (inputs / "binary.toml").write_bytes(b"\xff\xfe\x00garbage")


# ------------------------------------------------------------------------------ damage


def _writable(path: Path) -> None:
    os.chmod(path, os.stat(path).st_mode | 0o200)


def damage_file(path: Path, change: Callable[[bytes], bytes | None]) -> Undo:
    """Replace (or, for None, delete) a committed file; the undo restores bytes and mode."""
    original, mode = path.read_bytes(), os.stat(path).st_mode
    _writable(path)
    new = change(original)
    if new is None:
        path.unlink()
    else:
        path.write_bytes(new)

    def undo() -> None:
        if path.exists():
            _writable(path)
        path.write_bytes(original)
        os.chmod(path, mode)

    return undo


def flip_byte(data: bytes) -> bytes:
    """Flip the bits of the middle byte (same size, different hash)."""
    middle = len(data) // 2
    return data[:middle] + bytes([data[middle] ^ 0xFF]) + data[middle + 1 :]


def edit_manifest(directory: Path, change: Callable[[dict[str, Any]], None]) -> Undo:
    """Rewrite ``manifest.json`` after ``change(manifest)``."""

    def rewrite(data: bytes) -> bytes:
        manifest = json.loads(data)
        change(manifest)
        return json.dumps(manifest, indent=2).encode()

    return damage_file(directory / "manifest.json", rewrite)


def replace_consistently(directory: Path, name: str, content: bytes) -> Undo:
    """Replace a payload file AND fix its manifest entry: the hashes agree, the content is bad."""
    undo_file = damage_file(directory / name, lambda _: content)

    def fix(manifest: dict[str, Any]) -> None:
        manifest["files"][name] = {
            "sha256": hashlib.sha256(content).hexdigest(),
            "size": len(content),
        }

    undo_manifest = edit_manifest(directory, fix)

    def undo() -> None:
        undo_manifest()
        undo_file()

    return undo


def edit_json_consistently(
    directory: Path, name: str, change: Callable[[dict[str, Any]], None]
) -> Undo:
    """Change a JSON payload file (e.g. model.json) and its manifest entry to match."""
    data = json.loads((directory / name).read_bytes())
    change(data)
    return replace_consistently(directory, name, json.dumps(data, indent=2).encode())


def _tamper(plant: str, kind: str, name: str) -> Setup:
    return lambda env: damage_file(slot(env.store, plant, kind) / name, flip_byte)


def _delete(plant: str, kind: str, name: str) -> Setup:
    return lambda env: damage_file(slot(env.store, plant, kind) / name, lambda _: None)


def _newer_schema(plant: str, kind: str) -> Setup:
    return lambda env: edit_manifest(
        slot(env.store, plant, kind), lambda m: m.update(schema_version=m["schema_version"] + 1)
    )


def _corrupt_manifest(plant: str, kind: str) -> Setup:
    return lambda env: damage_file(
        slot(env.store, plant, kind) / "manifest.json", lambda data: data[: len(data) // 3]
    )


def _escaping_manifest(plant: str, kind: str) -> Setup:
    def change(manifest: dict[str, Any]) -> None:
        entry = next(iter(manifest["files"].values()))
        manifest["files"]["../../../../etc/passwd"] = entry

    return lambda env: edit_manifest(slot(env.store, plant, kind), change)


def _extra_file(plant: str, kind: str) -> Setup:
    def setup(env: Env) -> Undo:
        directory = slot(env.store, plant, kind)
        mode = os.stat(directory).st_mode
        os.chmod(directory, mode | 0o200)
        planted = directory / "planted.pkl"
        planted.write_bytes(b"\x80\x04K\x01.")

        def undo() -> None:
            planted.unlink()
            os.chmod(directory, mode)

        return undo

    return setup


def _symlinked(plant: str, kind: str, name: str) -> Setup:
    def setup(env: Env) -> Undo:
        target = slot(env.store, plant, kind) / name
        outside = env.work / f"outside-{name}"
        shutil.copy(target, outside)
        undo_file = damage_file(target, lambda _: None)
        target.symlink_to(outside)

        def undo() -> None:
            target.unlink()
            undo_file()

        return undo

    return setup


def _pickle_weights(env: Env) -> Undo:
    """model.pt replaced by a pickle whose loading would create a marker directory."""
    import io

    import torch

    marker = env.work / "UNPICKLED"

    class Payload:
        def __reduce__(self) -> tuple[Any, ...]:
            return (os.mkdir, (str(marker),))

    buffer = io.BytesIO()
    torch.save({"encoder.0.weight": Payload()}, buffer)
    undo = replace_consistently(slot(env.store, POLY, "aae"), "model.pt", buffer.getvalue())

    def check_and_undo() -> None:
        undo()
        if marker.exists():
            raise AssertionError("the pickle in model.pt was unpickled")

    return check_and_undo


def _corrupt_tags(plant: str, kind: str) -> Setup:
    def setup(env: Env) -> Undo:
        path = env.store / plant / kind / "tags.json"
        existed = path.exists()
        original = path.read_bytes() if existed else b""
        path.write_text('{"baseline": ')

        def undo() -> None:
            if existed:
                path.write_bytes(original)
            else:
                path.unlink()

        return undo

    return setup


def _empty_store(env: Env) -> Undo:
    """Move everything out of the store (the case sees an empty store); undo moves it back."""
    aside = env.work / "aside"
    aside.mkdir()
    for entry in list(env.store.iterdir()):
        entry.rename(aside / entry.name)

    def undo() -> None:
        for entry in list(aside.iterdir()):
            entry.rename(env.store / entry.name)

    return undo


def _without(plant: str, kind: str) -> Setup:
    """Hide every artifact of (plant, kind) (e.g. no critic trained yet)."""

    def setup(env: Env) -> Undo:
        folder = env.store / plant / kind
        aside = env.work / f"aside-{kind}"
        folder.rename(aside)
        return lambda: aside.rename(folder)

    return setup


def _store_file(env: Env) -> Undo:
    (env.work / "not-a-store").write_text("x")
    return lambda: None


# ------------------------------------------------------------------------------ the cases


def _write_modes(command: str, args: list[str], store_phrase: str = "not writable") -> list[Case]:
    """The store-write failures every writing command must survive."""
    return [
        Case(command, "store without write permission", args, store_phrase, mode="readonly"),
        Case(command, "write fails half-way (file size limit)", args, FULL_DISK, mode="fsize"),
        Case(command, "killed (SIGKILL) while writing", args, mode="kill"),
        Case(command, "interrupted (SIGINT) while writing", args, "interrupted", mode="interrupt"),
    ]


def _common(command: str, args: list[str]) -> list[Case]:
    """Bad plant, missing and unknown options, a store path that is a file."""
    return [
        Case(
            command,
            "unknown plant",
            [command, "--plant", "reactor9", *args[3:]],
            "unknown plant 'reactor9'",
        ),
        Case(command, "missing --plant", [command, *args[3:]], "--plant"),
        Case(command, "unknown option", [*args, "--frobnicate", "1"], "--frobnicate"),
        Case(
            command,
            "store path is a file",
            args,
            "is a file",
            setup=_store_file,
            store_arg="{work}/not-a-store",
        ),
    ]


DATASET_FILES = [
    ("missing column", "missing-column.parquet", "err_T"),
    ("extra column", "extra-column.parquet", "operator_note"),
    ("renamed column", "renamed-column.parquet", "u_Tc"),
    ("text in a numeric column", "string-reward.parquet", "'reward' must be numeric"),
    ("fractional step", "float-step.parquet", "'step' must be integer"),
    ("boolean signal column", "bool-column.parquet", "'P' must be numeric"),
    ("NaN value", "nan.parquet", "non-finite"),
    ("inf value", "inf.parquet", "non-finite"),
    ("-inf value", "neg-inf.parquet", "non-finite"),
    ("no rows", "no-rows.parquet", "no rows"),
    ("non-contiguous steps", "gap.parquet", "not contiguous"),
    ("duplicated step", "duplicated-step.parquet", "step 2 twice"),
    ("duplicated run", "duplicated-run.parquet", "run 0 appears in more than one block"),
    ("run not starting at step 0", "late-start.parquet", "starts at step 1"),
    ("rows out of order", "shuffled.parquet", "run"),
    ("too few runs to hold out", "one-run.parquet", "runs"),
    ("newer dataset schema", "newer-schema.parquet", "schema version 99"),
    ("other plant's data (metadata)", "other-plant-meta.parquet", PAPER),
    ("other plant's dataset file", "paper.parquet", PAPER),
    ("empty file", "empty.parquet", "cannot read"),
    ("truncated Parquet", "truncated.parquet", "cannot read"),
    ("CSV named .parquet", "csv.parquet", "cannot read"),
    ("corrupt embedded metadata", "bad-metadata.parquet", "metadata"),
    ("directory named .parquet", "dir.parquet", "directory"),
    ("file that does not exist", "nope.parquet", "does not exist"),
]


def _train_cases(command: str, section: str) -> list[Case]:
    base = [command, "--plant", "poly", "--profile", "small"]
    cases = _common(command, base)
    for name, filename, phrase in DATASET_FILES:
        cases.append(Case(command, name, [*base, "--dataset", f"{{inputs}}/{filename}"], phrase))
    tampered = [
        ("unknown dataset version", ["--dataset", "v99"], "v99", None),
        ("unknown dataset tag", ["--dataset", "nosuchtag"], "nosuchtag", None),
        ("other plant's dataset artifact", ["--dataset", f"{PAPER}/dataset/v1"], PAPER, None),
        ("artifact of another kind", ["--dataset", f"{POLY}/critic/v1"], "critic", None),
        ("malformed reference", ["--dataset", "a/b"], "malformed", None),
        ("tampered dataset (hash mismatch)", [], "sha256", _tamper(POLY, "dataset", "data.parquet")),
        ("dataset file deleted", [], "missing", _delete(POLY, "dataset", "data.parquet")),
        ("planted extra file", [], "planted.pkl", _extra_file(POLY, "dataset")),
        ("payload replaced by a symlink", [], "symlink", _symlinked(POLY, "dataset", "data.parquet")),
        ("manifest of a newer schema", [], "newer", _newer_schema(POLY, "dataset")),
        ("corrupt manifest", [], "corrupt manifest", _corrupt_manifest(POLY, "dataset")),
        ("manifest naming a path outside", [], "outside the artifact", _escaping_manifest(POLY, "dataset")),
        ("consistent artifact holding NaN", [], "non-finite", _consistent_nan_dataset),
        ("corrupt tags file, dataset by tag", ["--dataset", "baseline"], "corrupt tags", _corrupt_tags(POLY, "dataset")),
        ("no dataset in the store", [], "hoflon generate-data", _empty_store),
    ]  # fmt: skip
    for name, extra, phrase, setup in tampered:
        cases.append(Case(command, name, [*base, *extra], phrase, setup=setup))
    configs = [
        ("config file missing", "missing.toml", "does not exist"),
        ("config: invalid TOML", "invalid.toml", "invalid TOML"),
        ("config: not text", "binary.toml", "invalid TOML"),
        ("config: unknown key", "unknown-key.toml", f"unknown key 'bogus' in [{section}]"),
        ("config: wrong type", "wrong-type.toml", "wrong type"),
        ("config: value out of range", "out-of-range.toml", "invalid value"),
    ]
    for name, filename, phrase in configs:
        cases.append(Case(command, name, [*base, "--config", f"{{inputs}}/{filename}"], phrase))
    cases.append(
        Case(command, "unknown profile", [command, "--plant", "poly", "--profile", "huge"], "huge")
    )
    cases.append(Case(command, "seed not a number", [*base, "--seed", "x"], "--seed"))
    cases += _write_modes(command, base)
    return cases


def _consistent_nan_dataset(env: Env) -> Undo:
    import numpy as np
    import pandas as pd

    from hoflon_cli.data.io import write_dataset

    directory = slot(env.store, POLY, "dataset")
    frame = pd.read_parquet(directory / "data.parquet")
    frame.loc[3, "P"] = np.nan
    scratch = env.work / "nan-data.parquet"
    write_dataset(frame, {"plant": POLY}, scratch)
    return replace_consistently(directory, "data.parquet", scratch.read_bytes())


def _simulate_cases() -> list[Case]:
    base = ["simulate", "--plant", "poly", "--steps", "3"]
    cases = _common("simulate", base)[:3]  # simulate does not use the store
    cases += [
        Case("simulate", "unknown policy", [*base, "--policy", "mpc"], "mpc"),
        Case("simulate", "zero steps", ["simulate", "--plant", "poly", "--steps", "0"], "--steps"),
        Case("simulate", "negative steps", ["simulate", "--plant", "poly", "--steps", "-4"], "--steps"),
        Case("simulate", "steps not a number", ["simulate", "--plant", "poly", "--steps", "ten"], "--steps"),
        Case("simulate", "--action without constant", [*base, "--action", "0.5,0.5"], "--action"),
        Case("simulate", "constant without --action", [*base, "--policy", "constant"], "--action"),
        Case("simulate", "action of the wrong length", [*base, "--policy", "constant", "--action", "0.1,0.2,0.3"], "needs 2 values"),
        Case("simulate", "action out of bounds", [*base, "--policy", "constant", "--action", "9,0.5"], "outside its bounds"),
        Case("simulate", "action not numbers", [*base, "--policy", "constant", "--action", "hot,cold"], "comma-separated"),
        Case("simulate", "action NaN", [*base, "--policy", "constant", "--action", "nan,0.5"], "u_I"),
        Case("simulate", "action inf", [*base, "--policy", "constant", "--action", "0.5,inf"], "u_Tc"),
        Case("simulate", "negative seed", [*base, "--seed", "-1"], "seed"),
        Case("simulate", "--out in a missing directory", [*base, "--out", "{work}/no/such/dir/t.parquet"], "no/such/dir"),
        Case("simulate", "--out is a directory", [*base, "--out", "{work}"], "directory"),
        Case("simulate", "--plot in a missing directory", [*base, "--plot", "{work}/no/such/dir/t.png"], "no/such/dir"),
        Case("simulate", "--plot with an unknown format", [*base, "--plot", "{work}/t.xyz"], "xyz"),
        Case("simulate", "--out write fails half-way", [*base, "--out", "{work}/t.parquet"], FULL_DISK, mode="fsize"),
    ]  # fmt: skip
    return cases


def _generate_cases() -> list[Case]:
    base = ["generate-data", "--plant", "poly", "--runs", "3"]
    cases = _common("generate-data", base)
    cases += [
        Case("generate-data", "zero runs", ["generate-data", "--plant", "poly", "--runs", "0"], "--runs"),
        Case("generate-data", "negative runs", ["generate-data", "--plant", "poly", "--runs", "-2"], "--runs"),
        Case("generate-data", "runs not a number", ["generate-data", "--plant", "poly", "--runs", "many"], "--runs"),
        Case("generate-data", "zero jobs", [*base, "--jobs", "0"], "--jobs"),
        Case("generate-data", "negative seed", [*base, "--seed", "-5"], "seed"),
        Case("generate-data", "invalid tag name", [*base, "--tag", "my tag!"], "invalid tag name"),
        Case("generate-data", "reserved tag 'latest'", [*base, "--tag", "latest"], "reserved"),
        Case("generate-data", "reserved tag 'v3'", [*base, "--tag", "v3"], "reserved"),
        Case("generate-data", "corrupt tags file", [*base, "--tag", "new"], "corrupt tags", setup=_corrupt_tags(POLY, "dataset")),
        Case("generate-data", "unknown backend", [*base, "--backend", "spark"], "spark"),
        Case("generate-data", "--scheduler without dask", [*base, "--scheduler", "tcp://127.0.0.1:1"], "--scheduler"),
        Case("generate-data", "unreachable Dask scheduler", [*base, "--backend", "dask", "--scheduler", "tcp://127.0.0.1:1"], "scheduler"),
    ]  # fmt: skip
    cases += _write_modes("generate-data", base)
    return cases


def _control_cases() -> list[Case]:
    base = ["control", "--plant", "poly", "--episodes", "1", "--steps", "3", "--profile", "small"]
    cases = _common("control", base)
    hoflon_args = [*base, "--policy", "hoflon"]
    iql_args = [*base, "--policy", "iql"]
    cases += [
        Case("control", "unknown policy", [*base, "--policy", "mpc"], "mpc"),
        Case("control", "zero episodes", [*base, "--episodes", "0"], "--episodes"),
        Case("control", "zero jobs", [*base, "--jobs", "0"], "--jobs"),
        Case("control", "zero steps", [*base, "--steps", "0"], "--steps"),
        Case("control", "unknown solver", [*hoflon_args, "--solver", "magic"], "magic"),
        Case("control", "invalid tag name", [*hoflon_args, "--tag", "a b"], "invalid tag name"),
        Case("control", "unknown critic version", [*hoflon_args, "--critic", "v99"], "v99"),
        Case("control", "unknown AAE tag", [*hoflon_args, "--aae", "nosuchtag"], "nosuchtag"),
        Case("control", "other plant's critic", [*hoflon_args, "--critic", f"{PAPER}/critic/v1"], PAPER),
        Case("control", "AAE given as --critic", [*hoflon_args, "--critic", f"{POLY}/aae/v1"], "aae"),
        Case("control", "unknown dataset (--artifact)", [*hoflon_args, "--artifact", "v42"], "v42"),
        Case("control", "tampered critic model", hoflon_args, "sha256", setup=_tamper(POLY, "critic", "model.ubj")),
        Case("control", "tampered AAE weights", hoflon_args, "sha256", setup=_tamper(POLY, "aae", "model.pt")),
        Case("control", "tampered IQL model", iql_args, "sha256", setup=_tamper(POLY, "iql", "q.ubj")),
        Case("control", "AAE manifest of a newer schema", hoflon_args, "newer", setup=_newer_schema(POLY, "aae")),
        Case("control", "corrupt critic manifest", hoflon_args, "corrupt manifest", setup=_corrupt_manifest(POLY, "critic")),
        Case("control", "manifest naming a path outside", hoflon_args, "outside the artifact", setup=_escaping_manifest(POLY, "critic")),
        Case("control", "pickle in place of torch weights", hoflon_args, "model.pt", setup=_pickle_weights),
        Case("control", "consistent critic of the other plant", hoflon_args, "plant", setup=lambda env: edit_json_consistently(slot(env.store, POLY, "critic"), "model.json", lambda m: m.update(plant=PAPER))),
        Case("control", "consistent critic with other features", hoflon_args, "features", setup=lambda env: edit_json_consistently(slot(env.store, POLY, "critic"), "model.json", lambda m: m.update(features=m["features"][::-1]))),
        Case("control", "model.json of a newer schema", hoflon_args, "schema version", setup=lambda env: edit_json_consistently(slot(env.store, POLY, "critic"), "model.json", lambda m: m.update(schema_version=2))),
        Case("control", "consistent garbage critic model", hoflon_args, "model.ubj", setup=lambda env: replace_consistently(slot(env.store, POLY, "critic"), "model.ubj", b"garbage")),
        Case("control", "consistent garbage IQL model", iql_args, "q.ubj", setup=lambda env: replace_consistently(slot(env.store, POLY, "iql"), "q.ubj", b"garbage")),
        Case("control", "tampered training dataset", hoflon_args, "sha256", setup=_tamper(POLY, "dataset", "data.parquet")),
        Case("control", "no critic trained yet", hoflon_args, "hoflon train-critic", setup=_without(POLY, "critic")),
        Case("control", "no dataset in the store", hoflon_args, "hoflon generate-data", setup=_empty_store),
        Case("control", "config: unknown key", [*hoflon_args, "--config", "{inputs}/unknown-key.toml"], "unknown key 'bogus' in [control]"),
        Case("control", "config: wrong type", [*hoflon_args, "--config", "{inputs}/wrong-type.toml"], "w_q"),
        Case("control", "config: value out of range", [*hoflon_args, "--config", "{inputs}/out-of-range.toml"], "phi_percentile"),
        Case("control", "config: negative weight", [*hoflon_args, "--config", "{inputs}/negative-weight.toml"], "w_q"),
        Case("control", "config: invalid TOML", [*hoflon_args, "--config", "{inputs}/invalid.toml"], "invalid TOML"),
    ]  # fmt: skip
    cases += _write_modes("control", hoflon_args)
    # the same commit, after seconds of PI episodes instead of HOFLON's (the fast subset's kill)
    pi_args = [*base, "--policy", "pi"]
    cases.append(
        Case("control", "killed (SIGKILL) while writing a PI rollout", pi_args, mode="kill")
    )
    return cases


def _report_cases() -> list[Case]:
    base = ["report", "--plant", "poly"]
    cases = _common("report", base)
    cases += [
        Case("report", "unknown rollout version", [*base, "--rollout", "v99"], "v99"),
        Case("report", "unknown rollout tag", [*base, "--rollout", "nosuchtag"], "nosuchtag"),
        Case("report", "other plant's artifact", [*base, "--rollout", f"{PAPER}/critic/v1"], PAPER),
        Case("report", "dataset given as a rollout", [*base, "--rollout", f"{POLY}/dataset/v1"], "dataset"),
        Case("report", "malformed reference", [*base, "--rollout", "x/y"], "malformed"),
        Case("report", "tampered rollout", base, "sha256", setup=_tamper(POLY, "rollout", "episodes.parquet")),
        Case("report", "rollout manifest of a newer schema", [*base, "--rollout", "v1"], "newer", setup=_newer_schema(POLY, "rollout")),
        Case("report", "consistent rollout missing a column", [*base, "--rollout", "v1"], "lacks column", setup=_rollout_without_column),
        Case("report", "tampered dataset", base, "sha256", setup=_tamper(POLY, "dataset", "data.parquet")),
        Case("report", "no rollouts yet", base, "hoflon control", setup=_without(POLY, "rollout")),
        Case("report", "empty store", base, "hoflon generate-data", setup=_empty_store),
    ]  # fmt: skip
    cases += _write_modes("report", base)
    return cases


def _rollout_without_column(env: Env) -> Undo:
    """steps.parquet without its reward column, hashes fixed: nothing left to score."""
    import pandas as pd

    directory = slot(env.store, POLY, "rollout")
    frame = pd.read_parquet(directory / "steps.parquet").drop(columns=["reward"])
    scratch = env.work / "steps.parquet"
    frame.to_parquet(scratch, index=False)
    return replace_consistently(directory, "steps.parquet", scratch.read_bytes())


def _store_cases() -> list[Case]:
    critic = f"{POLY}/critic/v1"
    cases = [
        Case("store", "show: unknown version", ["store", "show", f"{POLY}/critic/v99"], "v99"),
        Case("store", "show: unknown tag", ["store", "show", "nosuchtag", "--plant", "poly", "--kind", "critic"], "nosuchtag"),
        Case("store", "show: malformed reference", ["store", "show", "a/b"], "malformed"),
        Case("store", "show: unknown kind", ["store", "show", "v1", "--kind", "model"], "unknown artifact kind 'model'"),
        Case("store", "show: invalid plant id", ["store", "show", "v1", "--plant", "Poly!"], "Poly!"),
        Case("store", "show: ambiguous reference", ["store", "show", "v1"], "ambiguous"),
        Case("store", "list: unknown kind", ["store", "list", "--kind", "models"], "models"),
        Case("store", "list: corrupt tags file", ["store", "list"], "corrupt tags", setup=_corrupt_tags(POLY, "critic")),
        Case("store", "verify: unknown reference", ["store", "verify", "nope"], "nope"),
        Case("store", "verify: tampered file", ["store", "verify"], "sha256", setup=_tamper(POLY, "critic", "model.ubj"), expect_in="output"),
        Case("store", "verify: newer schema", ["store", "verify"], "newer", setup=_newer_schema(POLY, "aae"), expect_in="output"),
        Case("store", "verify: path outside", ["store", "verify"], "outside the artifact", setup=_escaping_manifest(POLY, "iql"), expect_in="output"),
        Case("store", "tag: invalid name", ["store", "tag", critic, "best model"], "invalid tag name"),
        Case("store", "tag: reserved name", ["store", "tag", critic, "latest"], "reserved"),
        Case("store", "tag: unknown artifact", ["store", "tag", f"{POLY}/critic/v7", "best"], "v7"),
        Case("store", "tag: tampered artifact", ["store", "tag", critic, "best"], "sha256", setup=_tamper(POLY, "critic", "model.ubj")),
        Case("store", "tag: store without write permission", ["store", "tag", critic, "best"], "not writable", mode="readonly"),
        Case("store", "untag: unknown tag", ["store", "untag", "nosuch", "--plant", "poly", "--kind", "dataset"], "nosuch"),
        Case("store", "untag: missing --kind", ["store", "untag", "baseline", "--plant", "poly"], "--kind"),
        Case("store", "untag: store without write permission", ["store", "untag", "baseline", "--plant", "poly", "--kind", "dataset"], "not writable", mode="readonly"),
        Case("store", "rm: unknown artifact", ["store", "rm", f"{POLY}/aae/v5"], "v5"),
        Case("store", "rm: a parent without --force", ["store", "rm", f"{POLY}/dataset/v1"], "--force"),
        Case("store", "rm: store without write permission", ["store", "rm", f"{POLY}/report/v1"], "not writable", mode="readonly"),
        Case("store", "gc: negative age", ["store", "gc", "--max-age-minutes", "-1"], "--max-age-minutes"),
        Case("store", "gc: store without write permission", ["store", "gc"], "not writable", mode="readonly", setup=_dangling_tag),
        Case("store", "unknown subcommand", ["store", "frobnicate"], "frobnicate"),
        Case("store", "store path is a file", ["store", "list"], "is a file", setup=_store_file, store_arg="{work}/not-a-store"),
    ]  # fmt: skip
    return cases


def _dangling_tag(env: Env) -> Undo:
    """A tag pointing at a removed version: gc has something to write."""
    path = env.store / POLY / "critic" / "tags.json"
    path.write_text('{"gone": 9}\n')
    return lambda: path.unlink()


def build_cases() -> list[Case]:
    """Every (command × bad input) case of the matrix."""
    return [
        *_simulate_cases(),
        *_generate_cases(),
        *_train_cases("train-critic", "critic"),
        *_train_cases("train-aae", "aae"),
        *_train_cases("train-iql", "iql"),
        *_control_cases(),
        *_report_cases(),
        *_store_cases(),
    ]


FAST_CASES: frozenset[tuple[str, str]] = frozenset(
    (command, name)
    for command, names in {
        "simulate": ["unknown option"],
        "generate-data": [
            "store without write permission",
            "write fails half-way (file size limit)",
            "killed (SIGKILL) while writing",
        ],
        "train-critic": [
            "NaN value",
            "tampered dataset (hash mismatch)",
            "killed (SIGKILL) while writing",
        ],
        "train-aae": ["manifest naming a path outside"],
        "train-iql": ["payload replaced by a symlink"],
        "control": [
            "other plant's critic",
            "store without write permission",
            "killed (SIGKILL) while writing a PI rollout",
        ],
        "report": ["tampered rollout", "killed (SIGKILL) while writing"],
        "store": ["verify: tampered file", "rm: a parent without --force"],
    }.items()
    for name in names
)
"""``--fast``: one case of every kind of failure, spread over the commands: a bad option, a bad
dataset file, a bad or foreign reference, a tampered artifact, a read-only store, a write that
fails half-way, and a SIGKILL mid-write (the in-process suite covers the same inputs command by
command; these go through the real console script). SIGINT cases are left to the full matrix: CPython drops a KeyboardInterrupt
raised inside a weakref callback ("Exception ignored in ..."), so an interrupt that lands there is
lost, the command commits and exits 0, and such a case fails now and then."""


# ------------------------------------------------------------------------------ running a case


def snapshot(store: Path) -> dict[str, str]:
    """sha256 of every file of the store (lock files and ``.tmp/`` aside), and its directories."""
    found: dict[str, str] = {}
    if not store.exists():
        return found
    for folder, dirnames, filenames in os.walk(store):
        rel_folder = Path(folder).relative_to(store)
        if rel_folder.parts[:1] == (".tmp",):
            continue
        for name in dirnames:
            if rel_folder == Path(".") and name == ".tmp":
                continue
            found[str(rel_folder / name) + "/"] = "dir"
        for name in filenames:
            if name == ".lock":
                continue
            path = Path(folder) / name
            if path.is_symlink():
                found[str(rel_folder / name)] = "symlink:" + os.readlink(path)
            else:
                found[str(rel_folder / name)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def listing(store: Path) -> Any:
    """What ``store list --json`` prints (the same function, run here), or the error it raises."""
    from hoflon_cli.errors import HoflonError
    from hoflon_cli.jobs.inventory import listing as listing_rows
    from hoflon_cli.store import ArtifactStore

    try:
        return listing_rows(ArtifactStore(store, create=False), None, None)
    except HoflonError as err:
        return {"error": str(err)}


def verify_problems(store: Path) -> list[str]:
    """The artifacts ``store verify`` fails (the same check, run here), with their problems."""
    from hoflon_cli.errors import HoflonError
    from hoflon_cli.store import ArtifactStore

    try:
        return [
            f"{r.id}: {r.problem}" for r in ArtifactStore(store, create=False).verify() if not r.ok
        ]
    except HoflonError as err:
        return [str(err)]


def _fill(text: str, env: Env) -> str:
    return text.format(store=env.store, work=env.work, inputs=env.inputs)


def _readonly(store: Path) -> Undo:
    modes: dict[Path, int] = {}
    for folder, dirnames, _ in os.walk(store):
        for path in [Path(folder), *(Path(folder) / d for d in dirnames)]:
            modes[path] = os.stat(path).st_mode
            os.chmod(path, 0o555)
    for folder, _, filenames in os.walk(store):
        for name in filenames:
            path = Path(folder) / name
            if not path.is_symlink():
                os.chmod(path, os.stat(path).st_mode | 0o444)

    def undo() -> None:
        for path, mode in sorted(modes.items(), key=lambda item: len(item[0].parts)):
            os.chmod(path, mode)

    return undo


def _run_signalled(
    cmd: list[str], store: Path, sig: int, env: dict[str, str]
) -> tuple[subprocess.CompletedProcess[str], bool]:
    """Start ``cmd``; send ``sig`` as soon as a write is under way in the store's ``.tmp/``."""
    temp = store / ".tmp"
    before = set(os.listdir(temp)) if temp.is_dir() else set()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        process = subprocess.Popen(
            cmd, stdout=out, stderr=err, text=True, env=env, preexec_fn=_default_sigint
        )
        landed = False
        deadline = time.monotonic() + COMMAND_TIMEOUT_SECONDS
        while process.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(FileNotFoundError):
                writes = {n for n in set(os.listdir(temp)) - before if n.startswith("write.")}
                if writes:
                    process.send_signal(sig)
                    # only a write directory still there after the signal proves it landed
                    # mid-write (the writer may have renamed it into place in between)
                    landed = bool(writes & set(os.listdir(temp)))
                    break
            time.sleep(0.001)
        try:
            process.wait(timeout=COMMAND_TIMEOUT_SECONDS)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        out.seek(0)
        err.seek(0)
        done = subprocess.CompletedProcess(cmd, process.returncode, out.read(), err.read())
    return done, landed


SIGNAL_ATTEMPTS = 5
"""Kill/interrupt cases are retried (on a fresh copy) until the signal lands mid-write."""


@dataclass
class Matrix:
    """A prepared matrix: the store every case copies, the shared inputs, the environment."""

    scratch: Path
    prepared: Path
    inputs: Path
    env: dict[str, str]
    readonly: bool
    """Whether readonly cases can run (root, to run the command as uid 65534, and setpriv)."""


def readonly_supported() -> bool:
    """Whether readonly cases can run: as a normal user, or as root with setpriv.

    Root ignores permission bits, so root runs the command as uid 65534 through setpriv.
    """
    return os.geteuid() != 0 or shutil.which(_AS_NOBODY[0]) is not None


@contextlib.contextmanager
def open_matrix(base: Path | None = None) -> Any:
    """A scratch directory with a prepared store (:func:`prepare`), removed on leaving."""
    scratch = Path(tempfile.mkdtemp(prefix="hoflon-robustness-"))
    os.chmod(scratch, 0o755)
    try:
        mpl = scratch / "mpl"
        mpl.mkdir()
        env = _env(mpl)
        prepared, inputs = prepare(scratch, env, base)
        # uid 65534 (readonly cases) must be able to use matplotlib's cache too
        for path in [mpl, *mpl.rglob("*")]:
            os.chmod(path, 0o777 if path.is_dir() else 0o666)
        yield Matrix(scratch, prepared, inputs, env, readonly_supported())
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def run_case(case: Case, matrix: Matrix) -> Outcome:
    """Run one case (kill/interrupt: until the signal lands mid-write) and judge it."""
    outcome = _run_once(case, matrix)
    attempts = 1
    while case.mode in ("kill", "interrupt") and attempts < SIGNAL_ATTEMPTS:
        if "could not catch the command while it was writing" not in outcome.problems:
            break
        outcome = _run_once(case, matrix)
        attempts += 1
    if attempts > 1:
        outcome.note += f" (attempt {attempts})"
    return outcome


def _run_once(case: Case, matrix: Matrix) -> Outcome:
    """Run one case on a fresh copy of the prepared store and judge it."""
    work = Path(tempfile.mkdtemp(prefix="case-", dir=matrix.scratch))
    os.chmod(work, 0o755)
    env = Env(store=work / "store", work=work, inputs=matrix.inputs)
    shutil.copytree(matrix.prepared, env.store, symlinks=True)
    try:
        return _judge(case, env, matrix)
    except Exception as err:  # noqa: BLE001 - a broken case is reported, not the end of the run
        return Outcome(case=case, clean=False, problems=[f"the case itself failed: {err!r}"])
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _judge(case: Case, env: Env, matrix: Matrix) -> Outcome:
    undo = case.setup(env) if case.setup else None
    store_arg = _fill(case.store_arg, env) if case.store_arg else str(env.store)
    args = [_fill(a, env) for a in case.args]
    cmd = [sys.executable, "-m", "hoflon_cli.cli.main", "--store", store_arg, *args]
    listed_before, files_before = listing(env.store), snapshot(env.store)
    problems: list[str] = []
    note = ""
    started = time.perf_counter()
    undo_readonly = None
    if case.mode == "readonly":
        undo_readonly = _readonly(env.store)
    try:
        if case.mode in ("kill", "interrupt"):
            sig = signal.SIGKILL if case.mode == "kill" else signal.SIGINT
            done, landed = _run_signalled(cmd, env.store, sig, matrix.env)
            note = "signal sent during the write" if landed else "the write never started"
            if not landed:
                problems.append("could not catch the command while it was writing")
        else:
            popen: dict[str, Any] = {}
            if case.mode == "readonly" and os.geteuid() == 0:
                # root ignores permission bits; setpriv execs the same command line as 'nobody'
                cmd = [*_AS_NOBODY, *cmd]
                popen = {"cwd": str(env.work)}
            elif case.mode == "fsize":
                popen = {"preexec_fn": _fsize_limit}
            done = subprocess.run(
                cmd,
                capture_output=True,
                text=True,
                env=matrix.env,
                timeout=COMMAND_TIMEOUT_SECONDS,
                **popen,
            )
    finally:
        if undo_readonly is not None:
            undo_readonly()
    seconds = time.perf_counter() - started
    output = done.stdout + done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    if case.mode == "kill":
        if done.returncode != -signal.SIGKILL:
            problems.append(f"expected death by SIGKILL, got exit code {done.returncode}")
    else:
        if done.returncode == 0:
            problems.append("exit code 0")
        if len(lines) != 1:
            problems.append(f"stderr has {len(lines)} lines")
        where = done.stderr if case.expect_in == "stderr" else output
        phrases = [p.lower() for p in case.expect.split("|") if p]
        if phrases and not any(p in where.lower() for p in phrases):
            problems.append(f"message does not name the problem ({case.expect!r})")
    if "Traceback" in output:
        problems.append("traceback shown")
    if "internal error" in output:
        problems.append("internal error")
    if listing(env.store) != listed_before:
        problems.append("store listing changed")
    if snapshot(env.store) != files_before:
        problems.append("store files changed")
    try:
        if undo is not None:
            undo()
    except AssertionError as err:
        problems.append(str(err))
    failed = verify_problems(env.store)
    if failed:
        problems.append(f"store verify fails afterwards: {'; '.join(failed)}")
    return Outcome(
        case=case,
        clean=not problems,
        problems=problems,
        returncode=done.returncode,
        stderr=done.stderr.strip()[:400],
        seconds=seconds,
        note=note,
    )


def run_cases(
    cases: list[Case],
    matrix: Matrix,
    jobs: int = 1,
    on_outcome: Callable[[Outcome], None] | None = None,
) -> list[Outcome]:
    """Run ``cases`` (``jobs`` at a time, each on its own store copy); outcomes in case order."""
    if jobs <= 1:
        outcomes = []
        for case in cases:
            outcomes.append(run_case(case, matrix))
            if on_outcome is not None:
                on_outcome(outcomes[-1])
        return outcomes
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_case, case, matrix) for case in cases]
        for future in as_completed(futures):
            if on_outcome is not None:
                on_outcome(future.result())
        return [future.result() for future in futures]


def select(
    cases: list[Case],
    *,
    only: set[str] | None = None,
    match: str = "",
    fast: bool = False,
    readonly: bool = True,
) -> list[Case]:
    """The cases to run: by command, by name, the fast subset, readonly ones or not."""
    chosen = [
        c
        for c in cases
        if (not only or c.command in only)
        and match.lower() in c.name.lower()
        and (not fast or (c.command, c.name) in FAST_CASES)
        and (readonly or c.mode != "readonly")
    ]
    return chosen


def summarize(outcomes: list[Outcome], seconds: float) -> dict[str, Any]:
    """Per command the cases tried and handled cleanly and the others; totals; wall time."""
    commands: dict[str, dict[str, Any]] = {}
    for outcome in outcomes:
        row = commands.setdefault(outcome.case.command, {"tried": 0, "clean": 0, "not_clean": []})
        row["tried"] += 1
        row["clean"] += int(outcome.clean)
        if not outcome.clean:
            row["not_clean"].append(
                {"case": outcome.case.name, "problems": outcome.problems, "stderr": outcome.stderr}
            )
    return {
        "commands": commands,
        "tried": sum(row["tried"] for row in commands.values()),
        "clean": sum(row["clean"] for row in commands.values()),
        "seconds": round(seconds, 1),
    }


def describe(outcome: Outcome) -> str:
    """One line per case: ok/FAIL, command, name, exit code, time, message, problems."""
    mark = "ok  " if outcome.clean else "FAIL"
    return (
        f"{mark} {outcome.case.command:13s} {outcome.case.name:45s} rc={outcome.returncode} "
        f"{outcome.seconds:5.1f}s {outcome.note} | {outcome.stderr[:160]}"
        + ("" if outcome.clean else f"  <- {outcome.problems}")
    )


def main(argv: list[str] | None = None) -> int:
    """Run the matrix and print the JSON summary; exit status 1 when a case is not clean."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only", default="", help="Comma-separated commands to run (default: all)."
    )
    parser.add_argument("--match", default="", help="Only cases whose name contains this text.")
    parser.add_argument(
        "--fast",
        action="store_true",
        help="Only the representative subset (FAST_CASES: a handful per command).",
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="Cases run at the same time (default: 1)."
    )
    parser.add_argument(
        "--base",
        type=Path,
        default=None,
        help="Copy this store (it needs BASE_COMMANDS' artifacts) instead of building one.",
    )
    parser.add_argument("--list", action="store_true", help="Print the selected cases and stop.")
    parser.add_argument(
        "--verbose", action="store_true", help="Print every case's message to stderr."
    )
    options = parser.parse_args(argv)
    if options.jobs < 1:
        parser.error("--jobs must be at least 1")
    readonly = readonly_supported()
    cases = select(
        build_cases(),
        only={c for c in options.only.split(",") if c},
        match=options.match,
        fast=options.fast,
        readonly=readonly,
    )
    if options.list:
        for case in cases:
            print(f"{case.command:13s} {case.name}")
        return 0
    if not readonly:
        print("note: root without setpriv; readonly cases are left out", file=sys.stderr)
    started = time.perf_counter()

    def report(outcome: Outcome) -> None:
        if options.verbose:
            print(describe(outcome), file=sys.stderr, flush=True)

    with open_matrix(options.base) as matrix:
        outcomes = run_cases(cases, matrix, jobs=options.jobs, on_outcome=report)
    result = summarize(outcomes, time.perf_counter() - started)
    print(json.dumps(result, indent=2))
    return 0 if result["clean"] == result["tried"] else 1


if __name__ == "__main__":
    sys.exit(main())
