"""The address policy of webhooks (ccong.webhooks.egress), without a connection: every class of address that is not
globally routable is refused, under every spelling the operating system's resolver reads as that address
(decimal, hex, octal, short IPv4; IPv4 inside IPv6); URLs with another scheme or userinfo are refused; the
operator's allow list admits what it names and nothing else; a stored error is shown in fixed words only.
No resolver here asks DNS (numeric hosts, or a table)."""

from __future__ import annotations

import ipaddress

import pytest
from fixtures.egress import StubResolver, numeric_only
from pydantic import ValidationError

from ccong.cli.service import _describe
from ccong.settings import Settings
from ccong.webhooks import egress
from ccong.webhooks.egress import AllowList, EgressPolicy, Refused

#: (the URL's host, the class refused): every class, and the spellings of IPv4 that inet_aton takes
REFUSED = [
    ("0.0.0.0", "unspecified"), ("0", "unspecified"), ("0.1.2.3", "unspecified"), ("[::]", "unspecified"),
    ("127.0.0.1", "loopback"), ("127.9.9.9", "loopback"), ("2130706433", "loopback"), ("0x7f.1", "loopback"),
    ("0x7f000001", "loopback"), ("0x7f.0.0.1", "loopback"), ("127.1", "loopback"), ("017700000001", "loopback"),
    ("[::1]", "loopback"), ("[0:0:0:0:0:0:0:1]", "loopback"), ("[::ffff:127.0.0.1]", "loopback"),
    ("[::ffff:7f00:1]", "loopback"),
    ("169.254.169.254", "cloud metadata"), ("0xa9fea9fe", "cloud metadata"), ("2852039166", "cloud metadata"),
    ("[::ffff:169.254.169.254]", "cloud metadata"), ("[fd00:ec2::254]", "cloud metadata"),
    ("100.100.100.200", "cloud metadata"), ("168.63.129.16", "cloud metadata"),
    ("169.254.1.1", "link-local"), ("[fe80::1]", "link-local"),
    ("10.0.0.1", "private"), ("0xa.1", "private"), ("167772161", "private"), ("172.16.0.1", "private"),
    ("172.31.255.255", "private"), ("192.168.1.1", "private"), ("[::ffff:10.0.0.1]", "private"),
    ("100.64.0.1", "shared (carrier-grade NAT)"),
    ("[fc00::1]", "unique-local"), ("[fd12:3456::1]", "unique-local"),
    ("[fec0::1]", "site-local"),
    ("224.0.0.1", "multicast"), ("239.255.255.250", "multicast"), ("[ff02::1]", "multicast"),
    ("[ff0e::1]", "multicast"),
    ("240.0.0.1", "reserved"), ("255.255.255.255", "reserved"), ("[::7f00:1]", "reserved"),
    ("192.0.2.1", "special-purpose"), ("198.18.0.1", "special-purpose"), ("203.0.113.9", "special-purpose"),
    ("[2001:db8::1]", "special-purpose"),
    ("[64:ff9b::7f00:1]", "IPv4 inside IPv6: loopback"), ("[64:ff9b::a00:1]", "IPv4 inside IPv6: private"),
    ("[2002:a9fe:a9fe::1]", "IPv4 inside IPv6: cloud metadata"),
]


@pytest.mark.parametrize(("host", "kind"), REFUSED)
def test_every_class_of_address_is_refused_under_every_spelling(host: str, kind: str) -> None:
    with pytest.raises(Refused) as refused:
        EgressPolicy(resolver=numeric_only).target(f"http://{host}:8080/hook")
    assert refused.value.outcome == egress.REFUSED_ADDRESS
    assert f"a {kind}" in refused.value.reason and "globally routable" in refused.value.reason


def test_the_classes_are_those_documented() -> None:
    seen = {kind.split(" (")[0] for _, kind in REFUSED if not kind.startswith("IPv4 inside")}
    assert seen == {c.split(" (")[0] for c in egress.CLASSES}, "a class without a test, or a test without a class"
    print(f"\n{len(egress.CLASSES)} classes refused (and inside IPv6), {len(REFUSED)} spellings tested")


def test_a_name_is_judged_by_every_address_it_resolves_to() -> None:
    stub = StubResolver({"hooks.example.com": ["93.184.216.34", "2606:2800:220:1::1"],
                         "mixed.example.com": ["93.184.216.34", "10.0.0.7"]})
    policy = EgressPolicy(resolver=stub)
    target = policy.target("https://Hooks.Example.COM./in")
    assert target.host == "hooks.example.com" and target.port == 443
    assert target.addresses == ("93.184.216.34", "2606:2800:220:1::1")
    with pytest.raises(Refused, match="mixed.example.com resolves to a private address"):
        policy.target("https://mixed.example.com/in")  # one internal address is enough to refuse
    with pytest.raises(Refused) as refused:
        policy.target("http://nowhere.example.com/")
    assert refused.value.outcome == egress.NOT_RESOLVED
    assert stub.asked == ["hooks.example.com", "mixed.example.com", "nowhere.example.com"]


@pytest.mark.parametrize(("url", "why"), [
    ("ftp://example.com/x", "scheme 'ftp'"), ("file:///etc/passwd", "scheme 'file'"),
    ("gopher://example.com/", "scheme 'gopher'"), ("http://user:pw@example.com/", "user or password"),
    ("http://user@example.com/", "user or password"), ("http://@example.com/", "user or password"),
    ("http://ex ample.com/", "no spaces"), ("http://example.com/a b", "no spaces"), ("http://:80/x", "no host"),
    ("http://example.com:99999/", "port 99999"), ("http://0177.0.0.1/", "not a valid URL"),
])
def test_urls_refused_whatever_they_resolve_to(url: str, why: str) -> None:
    stub = StubResolver()
    with pytest.raises(Refused) as refused:
        EgressPolicy(resolver=stub).target(url)
    assert refused.value.outcome == egress.REFUSED_URL and why in refused.value.reason
    assert stub.asked == []  # refused before any lookup


def test_the_allow_list_admits_what_it_names_only() -> None:
    stub = StubResolver({"hooks.internal": ["10.1.2.3"], "other.internal": ["10.9.9.9"]})
    policy = EgressPolicy(resolver=stub, allow=AllowList.parse(["127.0.0.1", "hooks.internal", "192.168.0.0/16"]))
    assert policy.target("http://hooks.internal:9000/").addresses == ("10.1.2.3",)  # by name
    assert policy.target("http://192.168.4.5/").addresses == ("192.168.4.5",)  # by network
    assert policy.target("http://2130706433/").addresses == ("127.0.0.1",)  # the address, however spelled
    assert policy.target("http://[::ffff:127.0.0.1]/").addresses == ("127.0.0.1",)
    for url in ("http://other.internal/", "http://127.0.0.2/", "http://169.254.169.254/", "http://[::1]/"):
        with pytest.raises(Refused):
            policy.target(url)
    with pytest.raises(Refused) as refused:
        policy.target("http://user:pw@hooks.internal/")  # the URL rules hold for allowed hosts too
    assert refused.value.outcome == egress.REFUSED_URL
    assert not AllowList.parse([]) and AllowList.parse([" ", ""]) == AllowList()


def test_the_allow_setting_reads_a_list_and_refuses_nonsense(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().webhook_allow == [] and Settings().webhook_proxy is None
    monkeypatch.setenv("CCONG_WEBHOOK_ALLOW", "127.0.0.1, hooks.internal 10.20.0.0/16,[::1]")
    assert Settings().webhook_allow == ["127.0.0.1", "hooks.internal", "10.20.0.0/16", "[::1]"]
    allow = EgressPolicy.from_settings(Settings()).allow
    assert allow.hosts == {"hooks.internal"} and ipaddress.ip_address("::1") in allow.networks[-1]
    monkeypatch.setenv("CCONG_WEBHOOK_ALLOW", "http://hooks.internal/x")
    with pytest.raises(ValidationError, match="CCONG_WEBHOOK_ALLOW: 'http://hooks.internal/x' is neither"):
        Settings()


def test_serve_says_when_the_allow_list_or_a_proxy_is_on() -> None:
    off = _describe(Settings(), "127.0.0.1", 8000)
    assert "webhooks" not in off
    on = _describe(Settings(webhook_allow=["127.0.0.1", "hooks.internal"],
                            webhook_proxy="http://user:secret@proxy.internal:3128"), "127.0.0.1", 8000)
    assert "ccong serve: webhooks may also reach hooks.internal, 127.0.0.1/32 (CCONG_WEBHOOK_ALLOW)" in on
    assert "ccong serve: webhooks go through the proxy proxy.internal:3128" in on and "secret" not in on


def test_a_stored_error_is_shown_in_fixed_words() -> None:
    assert egress.public_outcome(None) is None
    for word in egress.OUTCOMES:
        assert egress.public_outcome(word) == word
    assert egress.public_outcome("HTTP 503") == "HTTP 503" and egress.public_outcome("answered 500") == "HTTP 500"
    # what earlier versions stored: the transport's text, which maps the network for whoever reads it
    assert egress.public_outcome("ConnectError: [Errno 111] Connection refused") == egress.CONNECTION_FAILED
    assert egress.public_outcome("HTTP 5000") == egress.CONNECTION_FAILED
