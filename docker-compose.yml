# swarmtrack on Docker: the zenoh router image plus one container per stage.
#   SWARMTRACK_API_KEY=change-me docker compose up --build
#   docker compose up --scale detector=3      # several detectors share the frame stream
#   docker compose --profile gpu up --scale detector=0 --scale detector-gpu=2   # detectors on NVIDIA GPUs
#   SWARMTRACK_POSTGRES_PASSWORD=... docker compose --profile postgres up --scale api=0
#       # the history on PostgreSQL, two API replicas on 127.0.0.1:8001 and :8002 (docs/history-postgresql.md)
# Containers talk over the compose network (hence allow_remote); the API is published on the
# host's loopback only.
x-bus: &bus
  SWARMTRACK_LOG_LEVEL: INFO
  # A work loop silent this long (wedged) exits the process, so `restart: unless-stopped` acts
  # (Docker marks a container unhealthy but never restarts it for that alone).
  SWARMTRACK_WATCHDOG_S: "30"
# Services without HTTP report liveness from their work loop (a heartbeat file, at most 15 s old).
x-heartbeat: &heartbeat
  test: ["CMD", "python", "-m", "swarmtrack_shared.healthcheck", "/tmp/heartbeat", "15"]
  interval: 10s
  timeout: 3s
  start_period: 30s
  retries: 3

services:
  router:
    restart: unless-stopped
    image: eclipse/zenoh:1.10.2
    # Listens inside the compose network only (no port is published); multicast scouting off.
    command: ["-l", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    healthcheck:
      test: ["CMD", "wget", "-qO-", "http://127.0.0.1:8000/@/local/router"]
      interval: 5s
      timeout: 3s
      retries: 10

  camera:
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: camera } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_CAMERA_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_CAMERA_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_CAMERA_BUS__CONNECT_TIMEOUT_MS: "-1"
      SWARMTRACK_CAMERA_SCENARIO: ${SWARMTRACK_SCENARIO:-paper_10}
      # A restarted camera goes on with seqs above those already in the history.
      SWARMTRACK_CAMERA_SEQ_ORIGIN: clock
      # Between containers frames travel over TCP, not shared memory: JPEG keeps them small.
      SWARMTRACK_CAMERA_ENCODING: jpeg
    depends_on:
      router: { condition: service_healthy }

  detector:
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: detector } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_DETECTOR_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_DETECTOR_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_DETECTOR_BUS__CONNECT_TIMEOUT_MS: "-1"
    depends_on:
      router: { condition: service_healthy }

  # The GPU profile: the detector image with onnxruntime-gpu and one GPU reserved per container.
  detector-gpu:
    restart: unless-stopped
    profiles: [gpu]
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: detector, ONNXRUNTIME: onnxruntime-gpu } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_DETECTOR_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_DETECTOR_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_DETECTOR_BUS__CONNECT_TIMEOUT_MS: "-1"
      SWARMTRACK_DETECTOR_BACKEND: '{"type": "onnx", "execution_provider": "cuda"}'
    deploy:
      resources:
        reservations:
          devices:
            - { driver: nvidia, count: 1, capabilities: [gpu] }
    depends_on:
      router: { condition: service_healthy }

  triangulator:
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: triangulator } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_TRIANGULATOR_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_TRIANGULATOR_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_TRIANGULATOR_BUS__CONNECT_TIMEOUT_MS: "-1"
    depends_on:
      router: { condition: service_healthy }

  tracker:
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: tracker } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_TRACKER_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_TRACKER_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_TRACKER_BUS__CONNECT_TIMEOUT_MS: "-1"
      # The id ledger: a restarted tracker goes on after the ids already in the history.
      SWARMTRACK_TRACKER_STATE_DIR: /data
    volumes:
      - tracker-state:/data
    depends_on:
      router: { condition: service_healthy }

  # Several rigs (profile multirig): each rig's camera, detector, triangulator and tracker with its
  # own SWARMTRACK_*_RIG_ID (and the cameras one SWARMTRACK_CAMERA_FRAME_CLOCK_EPOCH_S when
  # simulated), and this stage joining them into the world view on keys.tracks("world").
  fusion:
    profiles: [multirig]
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: fusion } }
    healthcheck: *heartbeat
    environment:
      <<: *bus
      SWARMTRACK_FUSION_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_FUSION_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_FUSION_BUS__CONNECT_TIMEOUT_MS: "-1"
      SWARMTRACK_FUSION_RIGS: ${SWARMTRACK_FUSION_RIGS:-["rig0", "rig1"]}
    depends_on:
      router: { condition: service_healthy }

  api:
    restart: unless-stopped
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: api } }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    environment:
      <<: *bus
      SWARMTRACK_API_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_API_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_API_BUS__CONNECT_TIMEOUT_MS: "-1"
      SWARMTRACK_API_HOST: 0.0.0.0
      SWARMTRACK_API_PORT: "8000"
      SWARMTRACK_API_DB_PATH: /data/history.sqlite3
      # Beyond loopback the API refuses to start without a key (header X-API-Key, 16+ characters).
      SWARMTRACK_API_API_KEY: ${SWARMTRACK_API_KEY:?set SWARMTRACK_API_KEY to a secret of 16 or more characters}
    volumes:
      - history:/data
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      router: { condition: service_healthy }

  # The postgres profile: the history on a PostgreSQL server, shared by two API replicas (each
  # serves current tracks itself; every replica writes every state and the server keeps one copy).
  postgres:
    restart: unless-stopped
    profiles: [postgres]
    image: postgres:15
    environment:
      POSTGRES_USER: swarmtrack
      POSTGRES_DB: swarmtrack
      POSTGRES_PASSWORD: ${SWARMTRACK_POSTGRES_PASSWORD:?set SWARMTRACK_POSTGRES_PASSWORD for the history server}
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "swarmtrack", "-d", "swarmtrack"]
      interval: 5s
      timeout: 3s
      retries: 10
    volumes:
      - pgdata:/var/lib/postgresql/data

  api-pg:
    restart: unless-stopped
    profiles: [postgres]
    build: { context: ., dockerfile: deploy/Dockerfile, args: { SERVICE: api } }
    deploy: { replicas: 2 }
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    environment:
      <<: *bus
      SWARMTRACK_API_BUS__CONNECT: '["tcp/router:7447"]'
      SWARMTRACK_API_BUS__ALLOW_REMOTE: "true"
      SWARMTRACK_API_BUS__CONNECT_TIMEOUT_MS: "-1"
      SWARMTRACK_API_HOST: 0.0.0.0
      SWARMTRACK_API_PORT: "8000"
      SWARMTRACK_API_DB_URL: postgresql://swarmtrack:${SWARMTRACK_POSTGRES_PASSWORD:?set SWARMTRACK_POSTGRES_PASSWORD}@postgres:5432/swarmtrack
      SWARMTRACK_API_API_KEY: ${SWARMTRACK_API_KEY:?set SWARMTRACK_API_KEY to a secret of 16 or more characters}
    ports:
      - "127.0.0.1:8001-8002:8000"
    depends_on:
      router: { condition: service_healthy }
      postgres: { condition: service_healthy }

volumes:
  history:
  tracker-state:
  pgdata:
