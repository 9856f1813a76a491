"""service.server: command-line options over the environment."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.server import settings_from_args


def test_arguments_override_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PATCHPOSE_PORT", "9000")
    monkeypatch.setenv("PATCHPOSE_MAX_DELAY_MS", "4")
    s = settings_from_args(["--host", "0.0.0.0", "--models", str(tmp_path)])
    assert (s.host, s.port, s.models_dir, s.max_delay_ms) == ("0.0.0.0", 9000, tmp_path, 4.0)
    assert settings_from_args(["--port", "1234", "--log-level", "debug"]).port == 1234


def test_bad_arguments_exit(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        settings_from_args(["--port", "x"])
    assert "invalid int" in capsys.readouterr().err


REPO = Path(__file__).resolve().parents[2]


def test_container_and_manifests_use_the_real_start_command_and_health_paths() -> None:
    """The Dockerfile and the k8s probes name a CLI subcommand and routes the app really has."""
    import re

    from service.app import create_app
    from service.cli import SUBCOMMANDS

    routes = set(create_app().openapi()["paths"])
    dockerfile = (REPO / "Dockerfile").read_text()
    entry = re.search(r'^ENTRYPOINT \["patchpose", "(\w+)"\]', dockerfile, re.M)
    assert entry is not None
    assert SUBCOMMANDS[entry.group(1)][0] == "service.server"
    health = re.findall(r"http://127\.0\.0\.1:\{port\}(/[\w/]+)", dockerfile)
    assert health
    assert set(health) <= routes
    assert "pip install -c constraints.txt ." in dockerfile
    assert re.search(r"^COPY .*\bconstraints\.txt\b", dockerfile, re.M)
    assert "!constraints.txt" in (REPO / ".dockerignore").read_text().splitlines()
    assert "[train" not in dockerfile
    assert re.search(r"^USER \d+", dockerfile, re.M)
    deployment = (REPO / "deploy" / "k8s" / "deployment.yaml").read_text()
    probe_paths = set(re.findall(r"path: (/health/\w+)", deployment))
    assert probe_paths == {"/health/live", "/health/ready"} <= routes
    for probe in ("startupProbe", "livenessProbe", "readinessProbe"):
        assert probe in deployment
    settings_env = set(re.findall(r"name: (PATCHPOSE_\w+)", deployment))
    from service.settings import Settings

    assert {f"PATCHPOSE_{k.upper()}" for k in Settings.model_fields} >= settings_env
    hpa = (REPO / "deploy" / "k8s" / "hpa.yaml").read_text()
    assert "kind: HorizontalPodAutoscaler" in hpa
    assert "name: patchpose" in hpa
    service = (REPO / "deploy" / "k8s" / "service.yaml").read_text()
    assert "targetPort: http" in service
    assert "name: http" in deployment


def test_the_drain_fits_in_the_deployments_grace_period() -> None:
    """preStop's sleep, then the drain (the manifest's, and the setting's default), inside the grace period."""
    import re

    from service.settings import Settings

    deployment = (REPO / "deploy" / "k8s" / "deployment.yaml").read_text()
    grace = int(re.search(r"terminationGracePeriodSeconds: (\d+)", deployment).group(1))  # type: ignore[union-attr]
    pre_stop = int(re.search(r'command: \["sleep", "(\d+)"\]', deployment).group(1))  # type: ignore[union-attr]
    drain = float(re.search(r'PATCHPOSE_DRAIN_TIMEOUT_S\n\s+value: "([\d.]+)"', deployment).group(1))  # type: ignore[union-attr]
    assert pre_stop + drain < grace
    assert pre_stop + Settings.model_fields["drain_timeout_s"].default < grace
