"""Webhooks cannot be aimed inside the network (issue 33.1, SSRF), shown on the real app (PostgreSQL) and its
real sender, with receivers on 127.0.0.1.

The check is made at delivery, not only at submission: a name answers a public address when the analysis is
submitted and an internal one when it is delivered (DNS rebinding), or the operator's allow list admits a URL at
submission and is off at delivery; either way the delivery is refused before any connection. A stub resolver
answers for names (a function of the sender, not a network mock), and a guard between the sender and the
network records every connection it is asked for and lets only 127.0.0.1 through, so no test sends traffic to
any other address, even if the policy were broken."""

from __future__ import annotations

import socket
import ssl
import subprocess
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient
from fixtures.egress import Guard, Server, StubResolver, numeric_only
from fixtures.service import wait_for

from ccong.webhooks import egress
from ccong.webhooks.egress import AllowList, EgressPolicy, Refused

pytestmark = pytest.mark.service
SHORT = {"np": 10, "nc": 5}
PUBLIC = "93.184.216.34"  # what a name answers at submission; nothing is ever sent there (the guard)


@dataclass
class Sender:
    policy: EgressPolicy
    resolver: StubResolver
    guard: Guard


@pytest.fixture()
def sender(app: Any, monkeypatch: pytest.MonkeyPatch) -> Sender:
    """The app's policy with the allow list off and a stub resolver; its sender's transport behind a guard."""
    policy: EgressPolicy = app.state.egress
    resolver = StubResolver()
    monkeypatch.setattr(policy, "resolver", resolver)
    monkeypatch.setattr(policy, "allow", AllowList())
    transport = app.state.webhooks.dispatcher.transport
    assert transport.policy is policy
    guard = Guard(transport.inner)
    monkeypatch.setattr(transport, "inner", guard)
    return Sender(policy, resolver, guard)


@pytest.fixture()
def receiver() -> Iterator[Server]:
    s = Server()
    yield s
    s.close()


def submit(client: TestClient, url: str) -> str:
    r = client.post("/api/v1/analyses", json={"builtin": "synthetic-bottleneck", "steps": 20, "options": SHORT,
                                              "callback_url": url})
    assert r.status_code == 202, r.text
    return str(r.json()["id"])


def end_all(client: TestClient, ids: list[str], state: str) -> dict[str, dict[str, Any]]:
    """Cancel the (queued) analyses, so their webhooks go, and wait for each to reach ``state``."""
    for aid in ids:
        assert client.post(f"/api/v1/analyses/{aid}/cancel").status_code == 200

    def reached() -> dict[str, dict[str, Any]] | None:
        got = {aid: client.get(f"/api/v1/analyses/{aid}/webhooks").json() for aid in ids}
        return got if all(w["state"] == state for w in got.values()) else None

    return wait_for(reached, 60, f"{len(ids)} webhooks to be {state}")  # type: ignore[no-any-return]


def assert_refused_once(webhook: dict[str, Any]) -> None:
    assert [(d["attempt"], d["ok"], d["status_code"], d["error"]) for d in webhook["items"]] == [
        (1, False, None, "refused address")], webhook  # and not retried: it would be refused again


#: one address of each refused class (and IPv4 inside IPv6), as a rebinding name answers it at delivery
AT_DELIVERY = ["0.0.0.0", "::", "127.0.0.1", "::1", "169.254.169.254", "fd00:ec2::254", "169.254.1.1", "fe80::1",
               "10.0.0.1", "172.16.0.1", "192.168.0.1", "100.64.0.1", "fc00::1", "fec0::1", "224.0.0.1", "ff02::1",
               "240.0.0.1", "255.255.255.255", "192.0.2.1", "2001:db8::1", "::ffff:127.0.0.1",
               "64:ff9b::a9fe:a9fe", "2002:a00:1::1"]


def test_a_rebinding_name_is_refused_at_delivery(client: TestClient, sender: Sender, receiver: Server) -> None:
    sender.resolver.table["rebind.test"] = [PUBLIC]
    aid = submit(client, f"http://rebind.test:{receiver.port}/hook")  # public now: accepted
    sender.resolver.table["rebind.test"] = ["127.0.0.1"]  # the receiver's address, at delivery
    assert_refused_once(end_all(client, [aid], "failed")[aid])
    assert sender.resolver.asked == ["rebind.test", "rebind.test"]  # at submission, and again at delivery
    assert sender.guard.hosts == [] and receiver.got == []  # refused before any connection


def test_every_refused_class_is_refused_at_delivery(client: TestClient, sender: Sender, receiver: Server) -> None:
    names = {f"c{i}.rebind.test": address for i, address in enumerate(AT_DELIVERY)}
    ids = []
    for name in names:
        sender.resolver.table[name] = [PUBLIC]
        ids.append(submit(client, f"http://{name}:{receiver.port}/hook"))
    sender.resolver.table.update({name: [address] for name, address in names.items()})
    for webhook in end_all(client, ids, "failed").values():
        assert_refused_once(webhook)
    assert sorted(sender.resolver.asked) == sorted(list(names) * 2)
    assert sender.guard.hosts == [] and receiver.got == []


def test_numeric_spellings_allowed_at_submission_are_refused_at_delivery(
        client: TestClient, sender: Sender, receiver: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    """The operator allowed every address when these were submitted, and no longer does when they are
    delivered: each spelling is read by the resolver, as the address a connection would go to."""
    hosts = ["2130706433", "0x7f.1", "0x7f000001", "127.1", "017700000001", "[::ffff:127.0.0.1]", "0",
             "0xa9fea9fe", "0xa.1"]
    monkeypatch.setattr(sender.policy, "allow", AllowList.parse(["0.0.0.0/0", "::/0"]))
    ids = [submit(client, f"http://{host}:{receiver.port}/hook") for host in hosts]
    monkeypatch.setattr(sender.policy, "allow", AllowList())
    for webhook in end_all(client, ids, "failed").values():
        assert_refused_once(webhook)
    assert sender.guard.hosts == [] and receiver.got == []  # the loopback ones would have reached the receiver


@pytest.mark.parametrize(("url", "why"), [
    ("http://127.0.0.1:{port}/hook", "127.0.0.1 is a loopback address"),
    ("http://0x7f.1:{port}/hook", "0x7f.1 resolves to a loopback address"),
    ("http://[::1]:{port}/hook", "::1 is a loopback address"),
    ("http://169.254.169.254/latest/meta-data/", "169.254.169.254 is a cloud metadata address"),
    ("http://[fd00:ec2::254]/latest/meta-data/", "fd00:ec2::254 is a cloud metadata address"),
    ("http://10.0.0.1/", "10.0.0.1 is a private address"),
    ("http://internal.test/", "internal.test resolves to a private address"),
    ("http://nowhere.test/", "nowhere.test does not resolve"),
    ("http://user:pw@example.test/", "user or password"),
    ("gopher://example.test/", "scheme 'gopher'"),
])
def test_submission_refuses_with_a_422_naming_callback_url(
        client: TestClient, sender: Sender, receiver: Server, url: str, why: str) -> None:
    sender.resolver.table["internal.test"] = ["10.0.0.5"]
    url = url.format(port=receiver.port)
    before = client.get("/api/v1/analyses").json()["total"]
    for path, body in (("/api/v1/analyses", {"builtin": "synthetic-bottleneck", "steps": 20, "callback_url": url}),
                       ("/api/v1/sweeps", {"builtin": "synthetic-bottleneck", "steps": 20, "values": [5000],
                                           "callback_url": url})):
        r = client.post(path, json=body)
        assert r.status_code == 422, r.text
        errors = r.json()["errors"]
        assert errors[0]["field"] == "callback_url" and why in errors[0]["message"], errors
    assert client.get("/api/v1/analyses").json()["total"] == before  # nothing stored
    assert sender.guard.hosts == [] and receiver.got == []


def test_the_connection_goes_to_the_address_checked(client: TestClient, sender: Sender, receiver: Server,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A name the stub maps to 127.0.0.1, allowed by name: the sender connects to 127.0.0.1, the address it
    checked (a second lookup would be the system's, which does not know the name: the guard would have seen
    the name and refused), and the receiver sees the name in Host."""
    monkeypatch.setattr(sender.policy, "allow", AllowList.parse(["receiver.test"]))
    sender.resolver.table["receiver.test"] = ["127.0.0.1"]
    aid = submit(client, f"http://receiver.test:{receiver.port}/hook")
    webhook = end_all(client, [aid], "delivered")[aid]
    assert [(d["ok"], d["status_code"], d["error"]) for d in webhook["items"]] == [(True, 204, None)]
    assert sender.guard.hosts == ["127.0.0.1"]
    assert sender.resolver.asked == ["receiver.test", "receiver.test"]
    assert [(path, h["host"]) for path, h in receiver.got] == [("/hook", f"receiver.test:{receiver.port}")]


def test_a_delivery_record_shows_fixed_words(client: TestClient, sender: Sender,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sender.policy, "allow", AllowList.parse(["127.0.0.1"]))
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    aid = submit(client, f"http://127.0.0.1:{closed}/hook")
    assert client.post(f"/api/v1/analyses/{aid}/cancel").status_code == 200
    first = wait_for(lambda: client.get(f"/api/v1/analyses/{aid}/webhooks").json()["items"], 30, "the first attempt")
    assert [(d["ok"], d["status_code"], d["error"]) for d in first] == [(False, None, "connection refused")]


# ---- the sender alone (no database): TLS, the outcomes, proxies ----


def guarded_client(policy: EgressPolicy, timeout_s: float, trust: ssl.SSLContext | None = None) -> httpx.Client:
    """The sender's client (``EgressPolicy.client``) with the guard before the network."""
    transport = egress.PinnedTransport(policy, trust)
    transport.inner = Guard(transport.inner)
    return egress.http_client(transport, timeout_s)


def certificate(tmp: Path, name: str) -> tuple[Path, Path]:
    key, cert = tmp / f"{name}.key", tmp / f"{name}.pem"
    try:
        subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                        "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "1", "-subj", f"/CN={name}",
                        "-addext", f"subjectAltName=DNS:{name}"], check=True, capture_output=True)
    except FileNotFoundError:
        pytest.skip("the openssl command is needed to make a test certificate")
    return key, cert


def tls_server(tmp: Path, name: str) -> tuple[Server, ssl.SSLContext]:
    """An https server with a certificate for ``name`` only (not 127.0.0.1), and a client context trusting it."""
    key, cert = certificate(tmp, name)
    server_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server_ctx.load_cert_chain(cert, key)
    client_ctx = ssl.create_default_context(cafile=str(cert))
    return Server(tls=server_ctx), client_ctx


def test_https_is_pinned_and_verified_against_the_name(tmp_path: Path) -> None:
    server, trust = tls_server(tmp_path, "receiver.test")
    try:
        resolver = StubResolver({"receiver.test": ["127.0.0.1"], "alias.test": ["127.0.0.1"]})
        policy = EgressPolicy(allow=AllowList.parse(["127.0.0.1"]), resolver=resolver)
        with guarded_client(policy, 5, trust) as c:
            r = c.post(f"https://receiver.test:{server.port}/hook", content=b"{}")
            assert r.status_code == 204 and str(r.request.url) == f"https://receiver.test:{server.port}/hook"
            # the same address under another name: the certificate does not name it, so no delivery
            with pytest.raises(httpx.ConnectError) as e:
                c.post(f"https://alias.test:{server.port}/hook", content=b"{}")
            assert egress.outcome_of(e.value) == egress.TLS_ERROR
            with pytest.raises(httpx.ConnectError) as e:  # and by its address: not in the certificate either
                c.post(f"https://127.0.0.1:{server.port}/hook", content=b"{}")
            assert egress.outcome_of(e.value) == egress.TLS_ERROR
        assert server.server_names[:2] == ["receiver.test", "alias.test"]  # SNI: the name, not the address
        assert [(path, h["host"]) for path, h in server.got] == [("/hook", f"receiver.test:{server.port}")]
        assert resolver.asked == ["receiver.test", "alias.test", "127.0.0.1"]
    finally:
        server.close()


def test_each_failure_has_its_word(tmp_path: Path) -> None:
    policy = EgressPolicy(allow=AllowList.parse(["127.0.0.1"]), resolver=numeric_only)
    silent = socket.socket()  # accepts connections and never answers
    silent.bind(("127.0.0.1", 0))
    silent.listen(8)
    garbage = socket.socket()  # answers something that is not HTTP
    garbage.bind(("127.0.0.1", 0))
    garbage.listen(8)

    def babble() -> None:
        conn, _ = garbage.accept()
        conn.recv(65536)
        conn.sendall(b"hello, this is not HTTP\r\n\r\n")
        conn.close()

    threading.Thread(target=babble, daemon=True).start()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    unavailable, redirect = Server(503), Server(302, headers={"Location": "http://169.254.169.254/latest/"})
    try:
        with guarded_client(policy, 0.5) as c:
            def outcome(url: str) -> str:
                try:
                    r = c.post(url, content=b"{}")
                except (Refused, httpx.HTTPError) as e:
                    return egress.outcome_of(e)
                return f"HTTP {r.status_code}"

            assert outcome(f"http://127.0.0.1:{closed}/") == egress.CONNECTION_REFUSED
            assert outcome(f"http://127.0.0.1:{silent.getsockname()[1]}/") == egress.TIMEOUT
            assert outcome(f"http://127.0.0.1:{garbage.getsockname()[1]}/") == egress.PROTOCOL_ERROR
            assert outcome(f"https://127.0.0.1:{unavailable.port}/") == egress.TLS_ERROR  # TLS to a plain server
            assert outcome(f"http://127.0.0.1:{unavailable.port}/") == "HTTP 503"
            assert outcome(f"http://127.0.0.1:{redirect.port}/") == "HTTP 302"  # a redirect is not followed
            assert outcome("http://10.0.0.1/") == egress.REFUSED_ADDRESS
            assert outcome("ftp://127.0.0.1/") == egress.REFUSED_URL
            assert outcome("http://not-a-number.test/") == egress.NOT_RESOLVED
        assert len(redirect.got) == 1
    finally:
        silent.close()
        garbage.close()
        unavailable.close()
        redirect.close()


def test_proxy_variables_are_ignored_and_the_operators_proxy_is_used(monkeypatch: pytest.MonkeyPatch) -> None:
    receiver, proxy = Server(), Server(200)
    try:
        for var in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy"):
            monkeypatch.setenv(var, f"http://127.0.0.1:{proxy.port}")
        monkeypatch.delenv("NO_PROXY", raising=False)
        monkeypatch.delenv("no_proxy", raising=False)
        direct = EgressPolicy(allow=AllowList.parse(["127.0.0.1"]), resolver=numeric_only)
        with guarded_client(direct, 5) as c:
            assert c.post(f"http://127.0.0.1:{receiver.port}/hook", content=b"{}").status_code == 204
        assert len(receiver.got) == 1 and proxy.got == []
        via = EgressPolicy(allow=AllowList.parse(["127.0.0.1"]), resolver=numeric_only,
                           proxy=f"http://127.0.0.1:{proxy.port}")
        with guarded_client(via, 5) as c:
            assert c.post(f"http://127.0.0.1:{receiver.port}/hook", content=b"{}").status_code == 200
            # the address is checked with a proxy too
            with pytest.raises(Refused):
                c.post("http://169.254.169.254/latest/meta-data/", content=b"{}")
        assert [path for path, _ in proxy.got] == [f"http://127.0.0.1:{receiver.port}/hook"]
        assert len(receiver.got) == 1
    finally:
        receiver.close()
        proxy.close()
