# One generic image for every escher service: the stack file picks the command.
#
#   docker build -f deploy/Dockerfile -t escher:latest .
#   docker compose -f deploy/demo.yaml up --exit-code-from demo-plant
#
# The stack files use loopback Zenoh endpoints (tcp/127.0.0.1:PORT), which `escher up`
# means literally; under Docker each service therefore runs with `network_mode: host`
# (set in the stack files; escher ignores that key).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# pybullet may build from source; the compiler is removed again in the same layer.
WORKDIR /opt/escher
COPY pyproject.toml setup.py README.md ./
COPY escher ./escher
COPY services ./services
COPY schemas ./schemas
COPY benchmarks ./benchmarks
RUN apt-get update \
 && apt-get install -y --no-install-recommends build-essential \
 && pip install . \
 && apt-get purge -y build-essential && apt-get autoremove -y \
 && rm -rf /var/lib/apt/lists/*

# Services run as an unprivileged user; recordings go to a volume.
RUN useradd --create-home --uid 1000 escher && mkdir -p /data && chown escher /data
USER escher
WORKDIR /data

# Compose gives each service its `command`; alone, the image explains itself.
CMD ["escher", "--help"]
