"""The vendored plotly.js bundle is the published file its README names, unchanged."""

from __future__ import annotations

import hashlib
import re

from app.web.pages import assets


def test_the_vendored_bundle_is_the_recorded_npm_file():
    readme = (assets.PLOTLY_JS.parent / "README.md").read_text()
    recorded = re.search(r"sha256 of the file: `([0-9a-f]{64})`", readme).group(1)
    assert hashlib.sha256(assets.PLOTLY_JS.read_bytes()).hexdigest() == recorded
    package, version = re.search(r"\*\*(plotly\.js-cartesian-dist-min) (\d+\.\d+\.\d+)\*\*",
                                 readme).groups()
    head = assets.PLOTLY_JS.read_bytes()[:200].decode()
    assert f"plotly.js (cartesian - minified) v{version}" in head
    assert "MIT" in (assets.PLOTLY_JS.parent / "plotly-cartesian.LICENSE").read_text()
    assert package in readme and "registry.npmjs.org" in readme


def test_the_bundle_is_served_under_its_hash_for_a_year(client):
    url = assets.plotly_url()
    assert url.endswith(hashlib.sha256(assets.PLOTLY_JS.read_bytes()).hexdigest()[:16])
    r = client.get(url, headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and r.content == assets.PLOTLY_JS.read_bytes()
    assert r.headers["content-encoding"] == "gzip"
    assert "immutable" in r.headers["cache-control"]
