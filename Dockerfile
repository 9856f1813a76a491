# patchpose inference service: onnxruntime + FastAPI, no torch, the default models baked in.
#   docker build -t patchpose:0.1.0 .
#   docker run --rm -p 8000:8000 patchpose:0.1.0
#   docker stop -t 30 <container>    # SIGTERM drains for PATCHPOSE_DRAIN_TIMEOUT_S (20 s); docker's default is 10 s
# Settings are PATCHPOSE_* environment variables (service/settings.py).

FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
# Only what the runtime needs: the base install of pyproject.toml is the service (no torch, no training).
COPY pyproject.toml README.md constraints.txt ./
COPY service ./service
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --upgrade pip \
 && /opt/venv/bin/pip install -c constraints.txt . \
 && /opt/venv/bin/python -c "import service.app, sys; assert 'torch' not in sys.modules"

FROM python:3.11-slim
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PATCHPOSE_HOST=0.0.0.0 \
    PATCHPOSE_PORT=8000 \
    PATCHPOSE_MODELS_DIR=/app/models \
    MALLOC_ARENA_MAX=2
RUN groupadd --system --gid 10001 patchpose \
 && useradd --system --uid 10001 --gid patchpose --home-dir /app --no-create-home patchpose
COPY --from=build /opt/venv /opt/venv
WORKDIR /app
COPY --chown=root:root models /app/models
USER 10001:10001
EXPOSE 8000
# Ready = every model loaded and warmed up, not draining (GET /health/ready answers 200).
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
  CMD python -c "import os, sys, urllib.request; port = os.environ.get('PATCHPOSE_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(f'http://127.0.0.1:{port}/health/ready', timeout=2).status == 200 else 1)"
# `patchpose serve` runs uvicorn on PATCHPOSE_HOST:PATCHPOSE_PORT with the models in PATCHPOSE_MODELS_DIR.
ENTRYPOINT ["patchpose", "serve"]
