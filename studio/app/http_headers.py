"""The grammar of the Host and Origin headers, checked before anything reads them (studio.app.viser_patches.Guard).

websockets' `Headers.get` raises when a header is repeated, and the guard's own checks assumed one well-formed value;
a request that breaks either is a bad request (400), answered before the Host and Origin are compared at all.
"""

from __future__ import annotations

import re

from websockets.http11 import Request

#: A Host header as RFC 9110 / 3986 write it: a bracketed IPv6 address or a reg-name (ASCII), then an optional port.
_HOST_HEADER = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._~%!$&'()*+,;=-]+)(:[0-9]{1,5})?")
#: An Origin header: "null" (an opaque origin) or scheme://host[:port], nothing after.
_ORIGIN_HEADER = re.compile(r"null|[A-Za-z][A-Za-z0-9+.-]*://" + _HOST_HEADER.pattern)


def malformed_headers(request: Request) -> str | None:
    """What is wrong with the request's Host and Origin headers (None: one well-formed Host, at most one
    well-formed Origin). Checked before anything else reads them, so a repeated header never reaches a
    `Headers.get` that raises."""
    hosts = request.headers.get_all("Host")
    if len(hosts) != 1:
        return f"a request needs exactly one Host header, not {len(hosts)}"
    if not _HOST_HEADER.fullmatch(hosts[0].strip()):
        return f"malformed Host header {hosts[0][:100]!r}"
    origins = request.headers.get_all("Origin")
    if len(origins) > 1:
        return f"a request may carry one Origin header, not {len(origins)}"
    if origins and not _ORIGIN_HEADER.fullmatch(origins[0].strip()):
        return f"malformed Origin header {origins[0][:100]!r}"
    return None
