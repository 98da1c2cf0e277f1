# swarmtrack triangulator service. Build from the repository root:
#   docker build -f services/triangulator/Dockerfile -t swarmtrack-triangulator .
FROM python:3.11-slim
WORKDIR /app
COPY shared /app/shared
COPY services/triangulator /app/services/triangulator
RUN pip install --no-cache-dir /app/shared /app/services/triangulator
ENV SWARMTRACK_HEARTBEAT_FILE=/tmp/heartbeat
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD python -m swarmtrack_shared.healthcheck /tmp/heartbeat 15
USER 1000
CMD ["python", "-m", "swarmtrack_triangulator"]
