# One image recipe for every swarmtrack service. Build from the repository root:
#   docker build -f deploy/Dockerfile --build-arg SERVICE=tracker -t swarmtrack-tracker .
# (docker-compose.yml does this for each service.)
# GPU detectors: --build-arg ONNXRUNTIME=onnxruntime-gpu swaps the CPU runtime for the CUDA one
# (its wheels bring the CUDA libraries; the host needs the NVIDIA driver and container toolkit).
FROM python:3.11-slim
ARG SERVICE
ARG ONNXRUNTIME=""
# OpenCV's wheels (camera, detector) need glib; it is small enough to keep the recipe single.
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY shared /app/shared
# The fusion stage runs the tracker's numerical core: its image installs that package too.
COPY services/tracker /app/services/tracker
COPY services/${SERVICE} /app/services/${SERVICE}
RUN test -n "${SERVICE}" && pip install --no-cache-dir /app/shared \
    $(if [ "${SERVICE}" = fusion ]; then echo /app/services/tracker; fi) /app/services/${SERVICE}
RUN if [ -n "${ONNXRUNTIME}" ]; then pip uninstall -y onnxruntime \
    && pip install --no-cache-dir "${ONNXRUNTIME}[cuda,cudnn]>=1.17"; fi
# The tracker's core (tracker and fusion images) runs numba-compiled steps: compiled here, at
# build time, into a cache the service's user can read (a container then starts in a second,
# not after seconds of compiling; numba's default cache beside the installed package is root's).
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN mkdir -p /opt/numba-cache && if [ "${SERVICE}" = tracker ] || [ "${SERVICE}" = fusion ]; then \
    python -c "from swarmtrack_tracker.core import Tracker3D; Tracker3D()"; fi && chown -R 1000 /opt/numba-cache
# The work loops touch this file; compose's healthchecks read its age.
ENV SWARMTRACK_HEARTBEAT_FILE=/tmp/heartbeat SERVICE_MODULE=swarmtrack_${SERVICE}
RUN mkdir -p /data && chown 1000 /data
USER 1000
CMD ["sh", "-c", "exec python -m ${SERVICE_MODULE}"]
