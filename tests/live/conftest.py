"""Fixtures of the live tests: tag maps for tests, a virtual plant in a thread, certificates.

Every test here runs a real asyncua server on 127.0.0.1 (a free port) in a background thread and
serves it with the toy models of ``tests/conftest.py``. The virtual plant steps as soon as the
service has written (no clock to wait for), so a sample costs a toy decision and two round trips.
"""

from __future__ import annotations

import copy
import datetime as dt
import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("asyncua")

from hoflon_cli.live.tagmap import _loads  # noqa: E402
from hoflon_cli.live.virtual import PlantThread, VirtualPlant  # noqa: E402

TAGS = Path(__file__).resolve().parents[2] / "hoflon_cli" / "configs" / "tags"

# Faults must show within one sample, and the return must come quickly at toy size.
TEST_SUPERVISOR = {
    "stale_samples": 0.5,  # one sample without a new source timestamp is stale
    "phi_threshold": math.inf,  # no far-off gate: toy models are far off most of the time
    "decision_budget_s": 0.3,
    "clean_samples": 2,
    "fallback": "pi",
}
MOVE_LIMITS = {"u_I": 0.5, "u_Tc": 30.0, "U1": 60.0, "U2": 40.0, "U3": 0.4, "U4": 40.0}
"""Move limits per sample in physical units (a fifth of each range, a quarter of u_Tc's)."""


def shipped(short: str) -> dict[str, Any]:
    """The shipped tag map of a plant, parsed."""
    return _loads((TAGS / f"{short}.toml").read_text(encoding="utf-8"), f"{short}.toml")


def _toml(value: Any) -> str:
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return json.dumps(value)


def dump_toml(data: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer for tag maps (tables of scalars)."""
    lines = [f"{k} = {_toml(v)}" for k, v in data.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + ("\n" if lines else "")
    for key, value in data.items():
        if isinstance(value, dict):
            name = f"{prefix}.{key}" if prefix else key
            body = dump_toml(value, name)
            text += (
                f"\n[{name}]\n{body}"
                if any(not isinstance(v, dict) for v in value.values())
                else body
            )
    return text


def test_tags(short: str, *, limits: bool = True, **supervisor: Any) -> dict[str, Any]:
    """The shipped map with the test supervisor, frozen-value check and heartbeat timeout."""
    data = copy.deepcopy(shipped(short))
    data["supervisor"] = {**TEST_SUPERVISOR, **supervisor}
    data["service"] = {"frozen_after": 1}
    data["heartbeat"]["timeout_samples"] = 0.5
    if limits:
        for name, table in data["signals"].items():
            if name in MOVE_LIMITS:
                table["move_limit"] = MOVE_LIMITS[name]
    return data


test_tags.__test__ = False  # type: ignore[attr-defined]  # a helper, not a test


@pytest.fixture
def tag_file(tmp_path: Path):
    """``tag_file(short, data=None, **supervisor)`` writes a test tag map; returns its path."""

    def write(short: str, data: dict[str, Any] | None = None, **supervisor: Any) -> Path:
        path = tmp_path / f"{short}-tags.toml"
        path.write_text(dump_toml(data if data is not None else test_tags(short, **supervisor)))
        return path

    return write


@contextmanager
def running(plant: Any, tags: Any, **options: Any) -> Iterator[PlantThread]:
    """A :class:`VirtualPlant` of ``plant`` serving ``tags`` in a thread (stopped on exit)."""
    virtual = VirtualPlant(plant, tags, **options)
    with PlantThread(virtual) as handle:
        yield handle


@pytest.fixture(scope="session")
def plants() -> Iterator[Any]:
    """``plants(POLY)``: the session's insecure virtual plant of a plant (shipped tag map).

    An OPC UA server takes seconds to start, so each test serves a new episode on the same
    one: ``handle = plants(POLY); handle.restart(episode=0, n_steps=6, faults=[...])``.
    """
    from hoflon_cli.live.tagmap import plant_tag_map

    cache: dict[str, PlantThread] = {}

    def get(plant: Any) -> PlantThread:
        if plant.short not in cache:
            handle = PlantThread(VirtualPlant(plant, plant_tag_map(plant), n_steps=1))
            cache[plant.short] = handle.__enter__()
        return cache[plant.short]

    yield get
    for handle in cache.values():
        handle.stop()


# ---------------------------------------------------------------------------- certificates


def _certificate(folder: Path, name: str, uri: str, *, server: bool) -> tuple[Path, Path]:
    """A self-signed OPC UA application certificate (RSA 2048, SHA-256) and its key, as PEM."""
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = rsa.generate_private_key(public_exponent=65537, key_size=2048)
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = dt.datetime.now(dt.timezone.utc)
    usage = ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName(
                [
                    x509.UniformResourceIdentifier(uri),
                    x509.DNSName("localhost"),
                    x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                ]
            ),
            critical=False,
        )
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=True,
                key_encipherment=True,
                data_encipherment=True,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = folder / f"{name}.pem", folder / f"{name}-key.pem"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.TraditionalOpenSSL,
            serialization.NoEncryption(),
        )
    )
    return cert_path, key_path


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    """Certificates made here with ``cryptography``: the server's, a trusted and a stranger's."""
    folder = tmp_path_factory.mktemp("certs")
    return {
        "server": _certificate(folder, "plant", "urn:hoflon:test:plant", server=True),
        "client": _certificate(folder, "client", "urn:hoflon:test:client", server=False),
        "stranger": _certificate(folder, "stranger", "urn:hoflon:test:stranger", server=False),
    }
