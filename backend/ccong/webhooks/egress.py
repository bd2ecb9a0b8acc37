"""Where webhooks may go: the address policy of callback URLs (server-side request forgery, OWASP API7).

A callback URL is an agency's input, and the service POSTs to it from inside the operator's network, so:

- Only ``http`` and ``https``, no userinfo (``user:pass@``), a host, a port in 1-65535.
- The host is resolved when a delivery is sent (and when the URL is submitted, for an early 422), and every
  address it resolves to must be globally routable. :func:`address_class` names the classes refused. A
  numeric spelling of IPv4 that the resolver accepts (``2130706433``, ``0x7f.1``, ``0x7f000001``, ``127.1``)
  is judged by the address the resolver answers, never by matching the string; an IPv6 address that carries
  an IPv4 address (``::ffff:a.b.c.d``, NAT64 ``64:ff9b::/96``, 6to4 ``2002::/16``) is judged by that too.
- The connection goes to the address that was checked: :class:`PinnedTransport` puts it in place of the
  URL's host, while ``Host`` and, for https, the TLS server name and the certificate check keep the name.
  There is no second lookup for a rebinding DNS server to answer differently.
- The environment's proxy variables are ignored (``trust_env=False``). ``CCONG_WEBHOOK_PROXY`` sends every
  delivery through the operator's proxy; the address is still checked here, but the proxy connects by name
  (it does its own lookup), so it should enforce the same egress policy.
- ``CCONG_WEBHOOK_ALLOW`` names hosts and networks the operator allows although they are not globally
  routable (a receiver on the same host, the tests' 127.0.0.1). Off by default.

The resolver is a plain function (:data:`Resolver`), so that a test can answer what a rebinding DNS server
would without sending any traffic.
"""

from __future__ import annotations

import ipaddress
import re
import socket
import ssl
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network
#: host, port -> the addresses (as text) a connection to them would use
Resolver = Callable[[str, int], Sequence[str]]

# ---- the fixed outcome words of a delivery record (never a transport's error text) ----
REFUSED_URL = "refused url"
REFUSED_ADDRESS = "refused address"
NOT_RESOLVED = "does not resolve"
TIMEOUT = "timeout"
CONNECTION_REFUSED = "connection refused"
TLS_ERROR = "tls error"
CONNECTION_FAILED = "connection failed"
PROTOCOL_ERROR = "protocol error"
PROXY_ERROR = "proxy error"
#: every outcome of a failed attempt but "HTTP <status>" (an answer other than 2xx)
OUTCOMES = (REFUSED_URL, REFUSED_ADDRESS, NOT_RESOLVED, TIMEOUT, CONNECTION_REFUSED, TLS_ERROR, CONNECTION_FAILED,
            PROTOCOL_ERROR, PROXY_ERROR)
#: every outcome a delivery record may show (the schema declares it)
OUTCOME_PATTERN = "^(HTTP [1-5][0-9][0-9]|" + "|".join(OUTCOMES) + ")$"
#: outcomes that another attempt cannot change: the delivery fails at once
FINAL = frozenset({REFUSED_URL, REFUSED_ADDRESS})

# ---- the address classes refused ----
_net = ipaddress.ip_network
#: instance metadata services: AWS/GCP/Azure/OpenStack (also link-local), AWS's IPv6 one (also unique-local),
#: Alibaba's (also shared address space) and Azure's platform address, which is public address space
METADATA = frozenset(ipaddress.ip_address(a) for a in (
    "169.254.169.254", "fd00:ec2::254", "100.100.100.200", "168.63.129.16"))
_THIS_NETWORK = _net("0.0.0.0/8")
_PRIVATE_V4 = (_net("10.0.0.0/8"), _net("172.16.0.0/12"), _net("192.168.0.0/16"))
_SHARED_V4 = _net("100.64.0.0/10")  # carrier-grade NAT (RFC 6598)
_UNIQUE_LOCAL = _net("fc00::/7")
_NAT64 = _net("64:ff9b::/96")
#: the classes, in the order they are tested (the first that holds names the refusal)
CLASSES = ("unspecified", "loopback", "cloud metadata", "link-local", "private", "shared (carrier-grade NAT)",
           "unique-local", "site-local", "multicast", "reserved", "special-purpose (not globally routable)")


def _embedded_ipv4(addr: ipaddress.IPv6Address) -> ipaddress.IPv4Address | None:
    """The IPv4 address an IPv6 address carries to (mapped, NAT64, 6to4), or None."""
    if addr.ipv4_mapped is not None:
        return addr.ipv4_mapped
    if addr in _NAT64:
        return ipaddress.IPv4Address(int(addr) & 0xFFFFFFFF)
    return addr.sixtofour


def address_class(addr: IPAddress) -> str | None:
    """The class of an address that is not globally routable (one of :data:`CLASSES`, with ``"IPv4 inside
    IPv6: "`` before it for an IPv6 address carrying such an IPv4 one); None for a global unicast address."""
    if isinstance(addr, ipaddress.IPv6Address):
        inner = _embedded_ipv4(addr)
        if inner is not None:
            inner_class = address_class(inner)
            return None if inner_class is None else f"IPv4 inside IPv6: {inner_class}"
    if addr.is_unspecified or addr in _THIS_NETWORK:
        return "unspecified"
    if addr.is_loopback:
        return "loopback"
    if addr in METADATA:
        return "cloud metadata"
    if addr.is_link_local:
        return "link-local"
    if any(addr in n for n in _PRIVATE_V4):
        return "private"
    if addr in _SHARED_V4:
        return "shared (carrier-grade NAT)"
    if addr in _UNIQUE_LOCAL:
        return "unique-local"
    if isinstance(addr, ipaddress.IPv6Address) and addr.is_site_local:
        return "site-local"
    if addr.is_multicast:  # Python counts most multicast as "global": it is not unicast
        return "multicast"
    if addr.is_reserved:
        return "reserved"
    if not addr.is_global:  # documentation, benchmarking, protocol assignments, discard, ...
        return "special-purpose (not globally routable)"
    return None


def parse_address(text: str) -> IPAddress:
    """A resolver's answer as an address (an IPv6 scope ``%eth0`` dropped; an IPv4-mapped one as its IPv4)."""
    addr = ipaddress.ip_address(text.split("%", 1)[0])
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        return addr.ipv4_mapped
    return addr


def system_resolver(host: str, port: int) -> list[str]:
    """The operating system's answer (getaddrinfo), in its order."""
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, proto=socket.IPPROTO_TCP)
    return [str(info[4][0]) for info in infos]


class Refused(Exception):
    """A callback URL or the address it resolved to is not allowed (or it did not resolve): ``outcome`` is the
    delivery record's word for it, ``reason`` says why in a sentence for the agency's 422."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome, self.reason = outcome, reason


#: the form of a callback URL, declared in the schema: http(s), an authority without "@", no whitespace
URL_PATTERN = r"^https?://[^\s/?#@]+([/?#][^\s]*)?$"


def url_problem(url: str) -> str | None:
    """Why a callback URL cannot be used whatever it resolves to (scheme, userinfo, form, host, port), or None."""
    try:
        parsed = httpx.URL(url)
    except (httpx.InvalidURL, ValueError) as e:
        return f"not a valid URL ({str(e).splitlines()[0][:120]}); give http(s)://host[:port]/path"
    if parsed.scheme not in ("http", "https"):
        return f"scheme '{parsed.scheme}' is not allowed; give an http:// or https:// URL"
    authority = re.split(r"[/?#]", url.split("://", 1)[-1], maxsplit=1)[0]
    if parsed.userinfo or "@" in authority:
        return "a URL with a user or password (user:pass@) is not allowed; put credentials in the path or query"
    if not re.match(URL_PATTERN, url, flags=re.IGNORECASE):
        return "give http(s)://host[:port]/path with no spaces in it"
    if not parsed.raw_host:
        return "the URL has no host; give http(s)://host[:port]/path"
    if parsed.port is not None and not 1 <= parsed.port <= 65535:
        return f"port {parsed.port} is not in 1-65535"
    return None


def _normal_host(raw_host: bytes | str) -> str:
    host = raw_host.decode("ascii") if isinstance(raw_host, bytes) else raw_host
    return host.lower().rstrip(".")


@dataclass(frozen=True)
class AllowList:
    """Hosts (by name, as the URL spells them) and networks that webhooks may reach although they are not
    globally routable. Parsed from ``CCONG_WEBHOOK_ALLOW``: entries are IP addresses, CIDR networks or names."""

    hosts: frozenset[str] = frozenset()
    networks: tuple[IPNetwork, ...] = ()

    @classmethod
    def parse(cls, entries: Iterable[str]) -> AllowList:
        hosts, networks = set(), []
        for entry in entries:
            entry = entry.strip()
            if not entry:
                continue
            try:
                networks.append(ipaddress.ip_network(entry.strip("[]"), strict=False))
            except ValueError:
                hosts.add(_normal_host(entry))
        return cls(frozenset(hosts), tuple(networks))

    def __bool__(self) -> bool:
        return bool(self.hosts or self.networks)

    def allows(self, host: str, addr: IPAddress) -> bool:
        return host in self.hosts or any(addr in n for n in self.networks)

    def describe(self) -> str:
        return ", ".join(sorted(self.hosts) + [str(n) for n in self.networks])


@dataclass(frozen=True)
class Target:
    """A callback URL's host and the addresses it resolved to, every one checked."""

    host: str
    port: int
    addresses: tuple[str, ...]


@dataclass
class EgressPolicy:
    """The policy (see the module doc); ``resolver`` may be replaced (a test's stub)."""

    allow: AllowList = field(default_factory=AllowList)
    resolver: Resolver = system_resolver
    proxy: str | None = None

    @classmethod
    def from_settings(cls, settings: Any) -> EgressPolicy:
        return cls(allow=AllowList.parse(settings.webhook_allow), proxy=settings.webhook_proxy)

    def target(self, url: str | httpx.URL) -> Target:
        """Resolve the URL's host and check every address; raise :class:`Refused` if one is not allowed."""
        problem = url_problem(str(url))
        if problem is not None:
            raise Refused(REFUSED_URL, problem)
        parsed = httpx.URL(str(url))
        host = _normal_host(parsed.raw_host)
        port = parsed.port or (443 if parsed.scheme == "https" else 80)
        try:
            answers = list(self.resolver(host, port))
        except (OSError, UnicodeError):
            answers = []
        if not answers:
            raise Refused(NOT_RESOLVED, f"its host {host} does not resolve to an address")
        addresses: list[str] = []
        for text in answers:
            try:
                addr = parse_address(text)
            except ValueError:
                raise Refused(REFUSED_ADDRESS, f"its host {host} resolves to something that is not an address") \
                    from None
            kind = address_class(addr)
            if kind is not None and not self.allow.allows(host, addr):
                what = f"{host} is" if host == str(addr) else f"its host {host} resolves to"
                raise Refused(REFUSED_ADDRESS, f"{what} a {kind} address; webhooks go only to globally routable "
                              "addresses (an operator may allow hosts or networks with CCONG_WEBHOOK_ALLOW)")
            if str(addr) not in addresses:
                addresses.append(str(addr))
        return Target(host, port, tuple(addresses))


def http_client(transport: PinnedTransport, timeout_s: float) -> httpx.Client:
    """The sender's client on a pinned transport: redirects not followed (a 3xx is an answer), the environment's proxy
    variables and .netrc not read."""
    return httpx.Client(transport=transport, timeout=timeout_s, follow_redirects=False, trust_env=False)


class PinnedTransport(httpx.BaseTransport):
    """Checks each request's URL with the policy, then connects to the address checked (see the module doc).

    Connections are not kept alive: a pooled TLS connection to one address, verified for one name, must not
    carry a request for another name that resolves there."""

    def __init__(self, policy: EgressPolicy, ssl_context: ssl.SSLContext | None = None) -> None:
        self.policy = policy
        verify: ssl.SSLContext | bool = ssl_context if ssl_context is not None else True
        # trust_env here reads only SSL_CERT_FILE / SSL_CERT_DIR (an operator's CA); proxies are the client's
        self.inner: httpx.BaseTransport = httpx.HTTPTransport(
            verify=verify, proxy=policy.proxy, trust_env=True, limits=httpx.Limits(max_keepalive_connections=0))

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        target = self.policy.target(request.url)
        if self.policy.proxy is not None:  # the proxy connects by name (its tunnel's TLS checks the name)
            return self.inner.handle_request(request)
        original = request.url
        last: httpx.ConnectError | None = None
        for address in target.addresses:  # the next checked address when one cannot be reached, as a resolver's
            request.url = original.copy_with(host=address)  # list is meant to be tried; Host keeps the name
            request.extensions = {**request.extensions, "sni_hostname": target.host}
            try:
                return self.inner.handle_request(request)
            except httpx.ConnectError as e:
                last = e
            finally:
                request.url = original
        assert last is not None
        raise last

    def close(self) -> None:
        self.inner.close()


def _causes(exc: BaseException) -> Iterable[BaseException]:
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def outcome_of(exc: Exception) -> str:
    """The fixed word of a failed attempt's exception (the transport's own text is for the operator's log)."""
    if isinstance(exc, Refused):
        return exc.outcome
    chain = list(_causes(exc))
    if isinstance(exc, httpx.ProxyError):
        return PROXY_ERROR
    if any(isinstance(e, ssl.SSLError) for e in chain):
        return TLS_ERROR
    if isinstance(exc, httpx.TimeoutException):
        return TIMEOUT
    if any(isinstance(e, ConnectionRefusedError) for e in chain):
        return CONNECTION_REFUSED
    if isinstance(exc, (httpx.RemoteProtocolError, httpx.LocalProtocolError, httpx.DecodingError)):
        return PROTOCOL_ERROR
    return CONNECTION_FAILED


def public_outcome(error: str | None) -> str | None:
    """A stored attempt's error as the agency may see it: the fixed words; the free text that earlier
    versions stored ("answered 500", the transport's message) becomes "HTTP 500" or "connection failed"."""
    if error is None or error in OUTCOMES:
        return error
    for prefix in ("HTTP ", "answered "):
        code = error[len(prefix):] if error.startswith(prefix) else ""
        if code.isdigit() and len(code) == 3 and code[0] in "12345":
            return f"HTTP {code}"
    return CONNECTION_FAILED
