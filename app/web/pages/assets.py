"""plotly.js served from this package, so charts work without the internet.

The bundle is plotly.js's partial "cartesian" bundle (npm ``plotly.js-cartesian-dist-min``,
vendored unchanged under ``static/vendor`` with its licence, version and hash recorded in
``static/vendor/README.md``): the trace types the charts use, 1.5 MB instead of the full
bundle's 4.8 MB, which the browser would otherwise fetch, parse and compile on a first visit.
"""

from __future__ import annotations

import gzip
import hashlib
from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import Response

router = APIRouter(include_in_schema=False)
PLOTLY_JS = Path(__file__).resolve().parent.parent / "static" / "vendor" / "plotly-cartesian.min.js"


@lru_cache(maxsize=1)
def _plotly_bodies() -> tuple[bytes, bytes]:
    raw = PLOTLY_JS.read_bytes()
    return raw, gzip.compress(raw, compresslevel=6, mtime=0)


@router.get("/static/vendor/plotly.min.js")
def plotly_js(request: Request) -> Response:
    """The minified plotly.js bundle (gzipped for browsers that accept it)."""
    raw, packed = _plotly_bodies()
    headers = {"Cache-Control": "public, max-age=31536000, immutable",
               "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", ""):
        headers["Content-Encoding"] = "gzip"
        return Response(packed, media_type="text/javascript", headers=headers)
    return Response(raw, media_type="text/javascript", headers=headers)


@lru_cache(maxsize=1)
def _plotly_hash() -> str:
    return hashlib.sha256(PLOTLY_JS.read_bytes()).hexdigest()[:16]


def plotly_url() -> str:
    """The bundle's URL with a hash of its content: a browser keeps it for a year and loads
    it once per visit; a new bundle gives a new URL."""
    return f"/static/vendor/plotly.min.js?v={_plotly_hash()}"
