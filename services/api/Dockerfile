# swarmtrack api service. Build from the repository root:
#   docker build -f services/api/Dockerfile -t swarmtrack-api .
FROM python:3.11-slim
WORKDIR /app
COPY shared /app/shared
COPY services/api /app/services/api
RUN pip install --no-cache-dir /app/shared /app/services/api
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import urllib.request,sys; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2).status != 200)"
RUN mkdir -p /data && chown 1000 /data
USER 1000
CMD ["python", "-m", "swarmtrack_api"]
