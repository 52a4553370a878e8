# syntax=docker/dockerfile:1
# fleetsafe: the REST service (`fleetsafe serve`), and the same image for the Dask scheduler and
# workers of docker/compose.yaml. Build from the repository root:
#   docker build -f docker/Dockerfile -t fleetsafe:0.1.0 .
# SUMO is the one the eclipse-sumo (sumo, netconvert) and libsumo Python packages bring; no
# distribution SUMO package is installed.

FROM python:3.11-slim-bookworm

# Shared libraries the SUMO binaries and libsumo of those wheels link against (X11 and GL come
# from SUMO's GUI parts; no display is ever opened).
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libgl1 libx11-6 libxext6 libxrender1 libxcb1 libexpat1 libbsd0 libatomic1 zlib1g \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/opt/fleetsafe/numba-cache \
    FLEETSAFE_NATIVE_CACHE_DIR=/opt/fleetsafe/native-cache \
    VIRTUAL_ENV=/opt/fleetsafe \
    PATH=/opt/fleetsafe/bin:$PATH

RUN python -m venv /opt/fleetsafe
WORKDIR /src
COPY pyproject.toml README.md ./
COPY assist ./assist
COPY api ./api
COPY service ./service
COPY sumo_nets ./sumo_nets
# The package and its pinned dependencies (libsumo, eclipse-sumo, eclipse-zenoh, dask, ...),
# then a check that SUMO, libsumo and Zenoh load in this image, the compiled kernels of the
# run's hot path built into numba's cache, and the C++ reader of SUMO state
# (service/native_read.cpp) built with a compiler that is removed again in the same layer
# (both caches readable by the unprivileged user below; a run needs no compiler once built).
RUN apt-get update \
    && apt-get install -y --no-install-recommends g++ \
    && pip install /src \
    && python -c "import libsumo, zenoh; from service.sumo_adapter import sumo_binary; import subprocess; subprocess.run([sumo_binary(), '--version'], check=True, stdout=subprocess.DEVNULL)" \
    && python -c "from service.compiled import warm; warm()" \
    && python -c "import sys; from service.native_read import warm; sys.exit(warm() is None)" \
    && chmod -R a+rwX /opt/fleetsafe/numba-cache /opt/fleetsafe/native-cache \
    && apt-get purge -y --auto-remove g++ \
    && rm -rf /var/lib/apt/lists/*

# An unprivileged user owns the data volume (SQLite store, API keys); nothing runs as root.
RUN groupadd --system --gid 10001 fleetsafe \
    && useradd --system --uid 10001 --gid fleetsafe --create-home --home-dir /home/fleetsafe fleetsafe \
    && mkdir -p /data \
    && chown fleetsafe:fleetsafe /data
USER fleetsafe
WORKDIR /home/fleetsafe
ENV FLEETSAFE_DATA_DIR=/data
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=15s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4).status != 200)"]

CMD ["fleetsafe", "serve", "--host", "0.0.0.0", "--port", "8000"]
