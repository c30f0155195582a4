"""Against a secured virtual plant (Basic256Sha256, Sign & Encrypt, a trust list and a password),
only the trusted client with the right password is served; every other is refused in one line
before anything is written. The certificates are made in the test with ``cryptography``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hoflon_cli.errors import HoflonError
from hoflon_cli.jobs.serve import serve
from hoflon_cli.jobs.store import open_store
from hoflon_cli.live.opcua import ClientSecurity
from hoflon_cli.live.tagmap import plant_tag_map
from hoflon_cli.live.virtual import PlantThread, ServerSecurity, VirtualPlant
from hoflon_cli.plants import POLY
from hoflon_cli.store import ArtifactStore


@pytest.fixture(scope="module")
def secured(certs):
    cert, key = certs["server"]
    security = ServerSecurity(cert=cert, key=key, trust=(certs["client"][0],), user="operator",
                              password="s3cret")  # fmt: skip
    with PlantThread(VirtualPlant(POLY, plant_tag_map(POLY), n_steps=2, security=security)) as h:
        yield h


def _client(certs, who: str = "client", **changes) -> ClientSecurity:
    cert, key = certs[who]
    options = {"cert": cert, "key": key, "server_cert": certs["server"][0], "user": "operator",
               "password": "s3cret", **changes}  # fmt: skip
    return ClientSecurity(**options)


def _serve(store: Path, tag_file, handle, security: ClientSecurity):
    handle.restart(seed=0, episode=0, n_steps=2)
    return serve(open_store(store), POLY, endpoint=handle.endpoint, tags=tag_file("poly"),
                 mode="control", security=security, profile="small", clock=1800,
                 samples=2)  # fmt: skip


def test_the_trusted_client_with_its_password_is_served(store, tag_file, secured, certs) -> None:
    result = _serve(store, tag_file, secured, _client(certs))
    assert result.summary["served"] == 2 and len(secured.plant.writes) == 2 * 2
    assert result.artifact.manifest["config"]["security"] == "Basic256Sha256/SignAndEncrypt"


@pytest.mark.parametrize(
    ("who", "changes", "why"),
    [
        ("client", {"insecure": True}, "refused the connection"),
        ("stranger", {}, "refused the connection"),
        ("client", {"password": "guess"}, "rejected the user name or password"),
        ("client", {"user": None, "password": None}, "refused the connection"),
    ],
    ids=["no-security", "untrusted-certificate", "wrong-password", "no-user"],
)
def test_every_other_client_is_refused_and_nothing_is_written(
    who, changes, why, store, tag_file, secured, certs
) -> None:
    with pytest.raises(HoflonError) as caught:
        _serve(store, tag_file, secured, _client(certs, who, **changes))
    message = str(caught.value)
    assert why in message and secured.endpoint in message and "\n" not in message
    assert secured.plant.writes == [] and secured.plant.k == 0  # not a single write, no step
    assert ArtifactStore(store).list(kind="session") == []
    assert list(store.glob(".sessions/*")) == []


def test_a_secured_connection_needs_its_files(store, tag_file, secured) -> None:
    with pytest.raises(HoflonError, match="needs --cert, --key, --server-cert"):
        _serve(store, tag_file, secured, ClientSecurity())
