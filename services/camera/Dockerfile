# swarmtrack camera service. Build from the repository root:
#   docker build -f services/camera/Dockerfile -t swarmtrack-camera .
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY shared /app/shared
COPY services/camera /app/services/camera
RUN pip install --no-cache-dir /app/shared /app/services/camera
ENV SWARMTRACK_HEARTBEAT_FILE=/tmp/heartbeat
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD python -m swarmtrack_shared.healthcheck /tmp/heartbeat 15
USER 1000
CMD ["python", "-m", "swarmtrack_camera"]
