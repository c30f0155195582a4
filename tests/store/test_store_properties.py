"""Property-based tests (hypothesis) of the artifact store.

Random sequences of commits, failed commits, removals, tags and gc keep versions unique and
increasing (never reused), ``latest`` on the newest complete artifact, tags on what they were
given, and ``verify`` passing; references, tag names, payload paths and manifests of any content
give a result or a one-line StoreError/ArtifactError, never another exception.

(The dataset-validation properties are in data/test_dataset_properties.py.)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from hoflon_cli.errors import ArtifactError, HoflonError, StoreError
from hoflon_cli.store import ArtifactStore, check_tag_name
from hoflon_cli.store.manifest import check_payload_path, read_manifest

FAST = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

# ------------------------------------------------------------------------------ the store

KINDS = ("dataset", "critic")
POLY = "polymerization-cstr"
"""A plant id: the store takes any well-formed one and knows nothing about plants."""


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
