"""/docs: a self-contained page (nothing loaded from elsewhere), or no docs at all with the setting off."""

from __future__ import annotations

import re
from pathlib import Path

from fastapi.testclient import TestClient

from service.app import create_app
from tests.service.conftest import make_settings


def test_docs_are_self_contained(client: TestClient) -> None:
    r = client.get("/docs")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "default-src 'none'" in r.headers["content-security-policy"]
    html = r.text
    assert "<script" not in html
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)
    assert "cdn" not in html.lower()
    for path in ("/pose", "/detect", "/health/ready", "X-Request-Timeout", "PoseJSONRequest"):
        assert path in html
    assert client.get("/redoc").status_code == 404  # FastAPI's CDN-backed pages are gone
    assert client.get("/openapi.json").status_code == 200


def test_docs_can_be_turned_off(models_dir: Path) -> None:
    with TestClient(create_app(make_settings(models_dir, docs=False))) as c:
        assert c.get("/docs").status_code == 404
        assert c.get("/openapi.json").status_code == 404
        assert c.get("/health/live").status_code == 200
