# quadgait's service image: Debian bookworm's Python 3.11, the project pip-installed into a venv (the
# README's ./dev script does the same with `pip install -e .[test]` into .venv), run as a non-root user.
#   docker build -t quadgait . && docker run -p 8000:8000 quadgait
# BASE selects the Debian bookworm image to start from; where no image registry is reachable,
# tests/docker/make_base.sh makes one from Debian's packages:
#   docker build --build-arg BASE=quadgait-base:bookworm -t quadgait .
# tests/docker/smoke.sh builds this image and walks TALOS through it.
ARG BASE=debian:bookworm-slim
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# The system libraries the wheels link against but do not carry (tests/docker/smoke.sh checks every
# shared object of the venv with ldd): libgomp1 for pinocchio (cmeel's OpenMP build; without it
# `import pinocchio` fails), libquadmath0 for cmeel's boost libraries.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      python3 python3-venv ca-certificates libgomp1 libquadmath0 \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# the dependencies first, from pyproject.toml alone: a change of the code rebuilds from the COPY below
COPY pyproject.toml README.md* ./
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/python -m pip install --upgrade pip \
 && /opt/venv/bin/python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" >/tmp/requirements.txt \
 && /opt/venv/bin/python -m pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

COPY engine ./engine
COPY app ./app
COPY static ./static
COPY robots ./robots
RUN /opt/venv/bin/python -m pip install --no-deps . \
 && /opt/venv/bin/python -m pip check

# example-robot-data ships ~40 robots (~400 MB); quadgait uses only TALOS: keep talos_data.
ENV ERD_DIR=/opt/venv/lib/python3.11/site-packages/cmeel.prefix/share/example-robot-data
RUN test -f "$ERD_DIR/robots/talos_data/robots/talos_reduced.urdf" \
 && find "$ERD_DIR/robots" -mindepth 1 -maxdepth 1 ! -name talos_data -exec rm -rf {} + \
 && test -f "$ERD_DIR/robots/talos_data/srdf/talos.srdf"

# The image's robots: TALOS built in; more by mounting robot files and listing them in
# QUADGAIT_ROBOT_FILES (JSON list). The repository's robots/ point at ../../shared/, absent here.
RUN mkdir -p /app/robots-extra && useradd --create-home --uid 10001 quadgait
ENV QUADGAIT_HOST=0.0.0.0 \
    QUADGAIT_PORT=8000 \
    QUADGAIT_DATA_DIR=/app/robots-extra
USER quadgait

EXPOSE 8000 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request; sys.exit(urllib.request.urlopen(f\"http://127.0.0.1:{os.environ.get('QUADGAIT_PORT', '8000')}/api/v1/health\", timeout=4).status != 200)"]
CMD ["quadgait", "serve"]
