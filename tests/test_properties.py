"""Property-based tests (hypothesis): dataset validation and the artifact store.

Dataset validation: every well-formed dataset is accepted, canonicalised and round-trips
through Parquet with the same bytes each time; every single corruption of one (a column
dropped, added or mistyped, a NaN/inf, a row dropped, repeated or swapped, a run repeated or
shifted) is a one-line DatasetError; and no frame whatsoever makes validation raise anything
but a DatasetError.

The store: random sequences of commits, failed commits, removals, tags and gc keep versions
unique and increasing (never reused), ``latest`` on the newest complete artifact, tags on what
they were given, and ``verify`` passing; references, tag names, payload paths and manifests of
any content give a result or a one-line StoreError/ArtifactError, never another exception.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from hoflon_cli.data.io import read_dataset, validate_dataset, write_dataset
from hoflon_cli.errors import ArtifactError, DatasetError, HoflonError, StoreError
from hoflon_cli.plants.registry import get_plant_spec
from hoflon_cli.store import ArtifactStore, check_tag_name
from hoflon_cli.store.manifest import check_payload_path, read_manifest

SPEC = get_plant_spec("poly")
SIGNALS = [c for c in SPEC.columns if c not in ("run_id", "step")]
FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# ------------------------------------------------------------------------------ datasets

finite = st.floats(-1e9, 1e9, allow_nan=False, allow_infinity=False)


@st.composite
def datasets(draw) -> pd.DataFrame:
    """A well-formed poly dataset: runs with ascending distinct ids, steps 0..n-1 in order."""
    lengths = draw(st.lists(st.integers(1, 5), min_size=1, max_size=4))
    ids = sorted(
        draw(st.sets(st.integers(0, 60_000), min_size=len(lengths), max_size=len(lengths)))
    )
    n = sum(lengths)
    index_dtype = draw(st.sampled_from([np.int64, np.int32, np.uint16]))
    signal_dtype = draw(st.sampled_from([np.float64, np.float32, np.int64]))
    data: dict[str, np.ndarray] = {
        "run_id": np.repeat(ids, lengths).astype(index_dtype),
        "step": np.concatenate([np.arange(k) for k in lengths]).astype(index_dtype),
    }
    values = draw(st.lists(finite, min_size=n * len(SIGNALS), max_size=n * len(SIGNALS)))
    matrix = np.asarray(values).reshape(n, len(SIGNALS))
    if signal_dtype is np.float32:
        matrix = np.clip(matrix, -1e30, 1e30)
    if signal_dtype is np.int64:
        matrix = np.round(matrix)
    for j, name in enumerate(SIGNALS):
        data[name] = matrix[:, j].astype(signal_dtype)
    return pd.DataFrame(data, columns=list(SPEC.columns))


@FAST
@given(frame=datasets())
def test_well_formed_datasets_are_accepted_in_canonical_form(frame: pd.DataFrame) -> None:
    out = validate_dataset(frame, SPEC)
    assert list(out.columns) == list(SPEC.columns)
    assert out["run_id"].dtype == np.int64 and out["step"].dtype == np.int64
    assert all(out[c].dtype == np.float64 for c in SIGNALS)
    np.testing.assert_array_equal(out[SIGNALS].to_numpy(), frame[SIGNALS].to_numpy(np.float64))
    np.testing.assert_array_equal(out["run_id"], frame["run_id"].astype(np.int64))


@settings(FAST, max_examples=20)
@given(frame=datasets(), meta_seed=st.integers(0, 2**31))
def test_datasets_round_trip_with_the_same_bytes(frame: pd.DataFrame, meta_seed: int) -> None:
    canonical = validate_dataset(frame, SPEC)
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "a.parquet", Path(tmp) / "b.parquet"
        meta = {"plant": SPEC.id, "seed": meta_seed}
        write_dataset(canonical, meta, a)
        write_dataset(canonical, meta, b)
        assert a.read_bytes() == b.read_bytes()
        back, back_meta = read_dataset(a, SPEC)
        pd.testing.assert_frame_equal(back, canonical, check_exact=True)
        assert back_meta == meta
        assert sorted(os.listdir(tmp)) == ["a.parquet", "b.parquet"]  # no temporary left


def _corrupt(frame: pd.DataFrame, how: str, data: st.DataObject) -> tuple[pd.DataFrame, str]:
    """One corruption of a well-formed frame and a phrase its error must contain."""
    frame = frame.copy()
    n = len(frame)
    column = data.draw(st.sampled_from(SIGNALS), label="column")
    if how == "drop-column":
        return frame.drop(columns=[column]), f"'{column}'"
    if how == "add-column":
        return frame.assign(operator_note=0.0), "'operator_note'"
    if how == "text-column":
        return frame.assign(**{column: frame[column].astype(str)}), f"'{column}'"
    if how == "non-finite":
        row = data.draw(st.integers(0, n - 1), label="row")
        value = data.draw(st.sampled_from([np.nan, np.inf, -np.inf]), label="value")
        frame[column] = frame[column].astype(np.float64)
        frame.loc[row, column] = value
        return frame, f"'{column}'"
    if how == "fractional-step":
        return frame.assign(step=frame["step"].astype(np.float64) + 0.25), "'step'"
    if how == "shift-run":
        run = data.draw(st.sampled_from(sorted(frame["run_id"].unique())), label="run")
        frame["step"] = frame["step"].astype(np.int64)
        frame.loc[frame["run_id"] == run, "step"] += data.draw(st.integers(1, 3), label="by")
        return frame, f"run {run}"
    if how == "repeat-run":
        run = data.draw(st.sampled_from(sorted(frame["run_id"].unique())), label="run")
        return pd.concat([frame, frame[frame["run_id"] == run]], ignore_index=True), "run"
    if how == "no-rows":
        return frame.iloc[:0], "no rows"
    # row-level corruptions: a row that is not the last of its run (it has a successor)
    last_of_run = frame["step"] == frame.groupby("run_id")["step"].transform("max")
    rows = list(np.flatnonzero(~last_of_run.to_numpy()))
    row = data.draw(st.sampled_from(rows), label="row") if rows else None
    if row is None:  # every run has a single step: repeat the first row instead
        row, how = 0, "repeat-row"
    run = int(frame["run_id"].iloc[row])
    if how == "drop-row":
        return frame.drop(index=row).reset_index(drop=True), f"run {run}"
    if how == "repeat-row":
        top = frame.iloc[: row + 1]
        return pd.concat(
            [top, frame.iloc[row : row + 1], frame.iloc[row + 1 :]], ignore_index=True
        ), f"run {run}"
    order = list(range(n))
    order[row], order[row + 1] = order[row + 1], order[row]
    return frame.iloc[order].reset_index(drop=True), f"run {run}"


CORRUPTIONS = [
    "drop-column",
    "add-column",
    "text-column",
    "non-finite",
    "fractional-step",
    "shift-run",
    "repeat-run",
    "no-rows",
    "drop-row",
    "repeat-row",
    "swap-rows",
]


@FAST
@given(frame=datasets(), how=st.sampled_from(CORRUPTIONS), data=st.data())
def test_every_single_corruption_is_a_one_line_dataset_error(
    frame: pd.DataFrame, how: str, data: st.DataObject
) -> None:
    bad, phrase = _corrupt(frame, how, data)
    with pytest.raises(DatasetError) as info:
        validate_dataset(bad, SPEC, source="upload.parquet")
    message = str(info.value)
    assert "\n" not in message and message.startswith("upload.parquet")
    assert phrase in message, (how, message)


column_values = st.one_of(
    st.lists(st.integers(-3, 3), min_size=0, max_size=6),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=0, max_size=6),
    st.lists(st.text(max_size=3), min_size=0, max_size=6),
    st.lists(st.booleans(), min_size=0, max_size=6),
    st.lists(st.one_of(st.none(), st.integers(), st.text(max_size=2)), min_size=0, max_size=6),
)


@FAST
@given(
    names=st.lists(
        st.one_of(st.sampled_from(list(SPEC.columns)), st.text(max_size=6)), max_size=18
    ),
    data=st.data(),
)
def test_no_frame_makes_validation_raise_anything_but_a_dataset_error(
    names: list[str], data: st.DataObject
) -> None:
    n = data.draw(st.integers(0, 6), label="rows")
    columns = {}
    for name in dict.fromkeys(names):
        values = data.draw(column_values, label=name)
        columns[name] = (values * (n // max(len(values), 1) + 1))[:n] if values else [0] * n
    frame = pd.DataFrame(columns)
    try:
        out = validate_dataset(frame, SPEC)
    except DatasetError as err:
        assert "\n" not in str(err)
    else:
        assert list(out.columns) == list(SPEC.columns)


# ------------------------------------------------------------------------------ the store

KINDS = ("dataset", "critic")
POLY = SPEC.id


class StoreMachine(RuleBasedStateMachine):
    """The store against a model: {kind: {version: payload}}, tags, and the highest number."""

    def __init__(self) -> None:
        super().__init__()
        self.tmp = Path(tempfile.mkdtemp(prefix="hoflon-prop-"))
        self.store = ArtifactStore(self.tmp / "store")
        self.versions: dict[str, dict[int, bytes]] = {k: {} for k in KINDS}
        self.tags: dict[str, dict[str, int]] = {k: {} for k in KINDS}
        self.highest = {k: 0 for k in KINDS}

    def teardown(self) -> None:
        for path in self.tmp.rglob("*"):
            if path.is_file() and not path.is_symlink():
                os.chmod(path, 0o644)
        shutil.rmtree(self.tmp)

    @rule(kind=st.sampled_from(KINDS), payload=st.binary(max_size=64))
    def commit(self, kind: str, payload: bytes) -> None:
        with self.store.create(kind, POLY, config={"n": len(payload)}) as writer:
            (writer.path / "data.bin").write_bytes(payload)
        art = writer.artifact
        assert art.version == self.highest[kind] + 1  # never a number used before
        self.highest[kind] = art.version
        self.versions[kind][art.version] = payload

    @rule(kind=st.sampled_from(KINDS), payload=st.binary(max_size=16))
    def failed_commit(self, kind: str, payload: bytes) -> None:
        with pytest.raises(RuntimeError, match="crash"):
            with self.store.create(kind, POLY) as writer:
                (writer.path / "data.bin").write_bytes(payload)
                raise RuntimeError("crash")

    @precondition(lambda self: any(self.versions.values()))
    @rule(data=st.data())
    def remove(self, data: st.DataObject) -> None:
        kind = data.draw(st.sampled_from([k for k in KINDS if self.versions[k]]))
        version = data.draw(st.sampled_from(sorted(self.versions[kind])))
        result = self.store.rm(f"v{version}", kind=kind, plant=POLY)
        assert sorted(result.removed_tags) == sorted(
            n for n, v in self.tags[kind].items() if v == version
        )
        del self.versions[kind][version]
        self.tags[kind] = {n: v for n, v in self.tags[kind].items() if v != version}

    @precondition(lambda self: any(self.versions.values()))
    @rule(data=st.data(), name=st.sampled_from(["best", "baseline", "paper-run", "x.1"]))
    def tag(self, data: st.DataObject, name: str) -> None:
        kind = data.draw(st.sampled_from([k for k in KINDS if self.versions[k]]))
        version = data.draw(st.sampled_from(sorted(self.versions[kind])))
        self.store.tag(f"v{version}", name, kind=kind, plant=POLY)
        self.tags[kind][name] = version

    @rule()
    def gc(self) -> None:
        result = self.store.gc()
        assert result.removed_tags == []  # rm already took the tags of what it removed

    @rule(ref=st.one_of(st.text(max_size=24), st.sampled_from(["v1", "latest", "best", "v2\n"])))
    def resolve_anything(self, ref: str) -> None:
        try:
            art = self.store.resolve(ref)
        except StoreError as err:
            assert isinstance(err, HoflonError) and "\n" not in str(err)
        else:
            assert art.version in self.versions[art.kind]

    @invariant()
    def matches_the_model(self) -> None:
        for kind in KINDS:
            listed = {a.version: a for a in self.store.list(kind=kind, plant=POLY)}
            assert sorted(listed) == sorted(self.versions[kind])
            for version, payload in self.versions[kind].items():
                assert listed[version].file("data.bin").read_bytes() == payload
            latest = self.store.latest(kind, POLY)
            newest = max(self.versions[kind], default=None)
            assert (latest.version if latest else None) == newest
            assert self.store.tags(kind, POLY) == dict(sorted(self.tags[kind].items()))
            for name, version in self.tags[kind].items():
                assert self.store.resolve(name, kind=kind, plant=POLY).version == version
        assert all(r.ok for r in self.store.verify())
        temp = self.store.root / ".tmp"
        assert not temp.exists() or list(temp.iterdir()) == []


TestStoreMachine = StoreMachine.TestCase
TestStoreMachine.settings = settings(
    max_examples=15, stateful_step_count=12, deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)  # fmt: skip


@pytest.fixture(scope="module")
def small_store(tmp_path_factory) -> ArtifactStore:
    store = ArtifactStore(tmp_path_factory.mktemp("props") / "store")
    for kind in KINDS:
        for _ in range(2):
            with store.create(kind, POLY) as writer:
                (writer.path / "data.bin").write_bytes(b"x")
    store.tag("v1", "best", kind="critic", plant=POLY)
    return store


REF_PIECES = ["poly", POLY, "paper-machine", "critic", "dataset", "v1", "V02", "3", "latest"]
references = st.one_of(
    st.text(max_size=40),
    st.lists(
        st.sampled_from([*REF_PIECES, "best", "/", "\n", "\t", " ", "..", "é", "\x00"]), max_size=6
    ).map("".join),
)


@FAST
@given(ref=references, kind=st.sampled_from([None, *KINDS, "model", "crit\nic"]))
def test_any_reference_resolves_or_is_a_store_error(
    small_store: ArtifactStore, ref: str, kind: str | None
) -> None:
    try:
        art = small_store.resolve(ref, kind=kind, plant=POLY if kind else None)
    except StoreError as err:
        assert str(err).strip() and "\n" not in str(err)
    else:
        assert art.kind == (kind or art.kind) and art.version in (1, 2)


TAG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


@FAST
@given(name=st.one_of(st.text(max_size=70), st.from_regex(TAG, fullmatch=True)))
def test_tag_names_are_validated(small_store: ArtifactStore, name: str) -> None:
    reserved = name.lower() == "latest" or re.fullmatch(r"[vV]?0*\d+", name) is not None
    if TAG.match(name) and not reserved:
        assert check_tag_name(name) == name
    else:
        with pytest.raises(StoreError):
            check_tag_name(name)


@FAST
@given(
    name=st.one_of(
        st.text(max_size=30),
        st.lists(st.sampled_from(["..", ".", "", "a", "b.bin", "\\", "C:", "/"]), max_size=5).map(
            "/".join
        ),
    )
)
def test_payload_paths_that_are_accepted_stay_inside_the_artifact(name: str) -> None:
    root = "/store/poly/critic/v0001"
    try:
        check_payload_path(name)
    except ArtifactError as err:
        assert "\n" not in str(err)
    else:
        resolved = os.path.normpath(os.path.join(root, name))
        assert resolved.startswith(root + "/") and resolved != f"{root}/manifest.json"


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=20,
)
manifest_like = st.fixed_dictionaries(
    {},
    optional={
        "schema_version": st.one_of(st.integers(-1, 3), st.text(max_size=2), st.booleans()),
        "id": st.text(max_size=12),
        "kind": st.sampled_from(["critic", "dataset", "x"]),
        "plant": st.text(max_size=12),
        "version": st.one_of(st.integers(-1, 5), st.text(max_size=2)),
        "files": st.one_of(
            json_values,
            st.dictionaries(
                st.text(max_size=10),
                st.fixed_dictionaries({"sha256": st.text(max_size=64), "size": st.integers(-2, 9)}),
                max_size=3,
            ),
        ),
        "parents": json_values,
        "metrics": json_values,
    },
)


@FAST
@given(
    content=st.one_of(
        manifest_like.map(json.dumps),
        json_values.map(json.dumps),
        st.binary(max_size=40).map(lambda b: b.decode("latin-1")),
    )
)
def test_any_manifest_is_read_or_refused_as_an_artifact_error(content: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "manifest.json").write_text(content, encoding="utf-8")
        try:
            manifest = read_manifest(Path(tmp), "polymerization-cstr/critic/v1")
        except ArtifactError:
            pass
        else:
            assert isinstance(manifest, dict) and isinstance(manifest["files"], dict)
