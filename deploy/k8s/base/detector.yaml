# Detectors share the frames (the camera routes each to one live worker); the HPA scales them.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: detector
spec:
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: detector }
  template:
    metadata:
      labels: { app.kubernetes.io/name: detector }
    spec:
      containers:
        - name: detector
          image: swarmtrack-detector
          env:
            - { name: SWARMTRACK_DETECTOR_BUS__CONNECT, value: '["tcp/router:7447"]' }
            - { name: SWARMTRACK_DETECTOR_BUS__ALLOW_REMOTE, value: "true" }
            - { name: SWARMTRACK_DETECTOR_BUS__CONNECT_TIMEOUT_MS, value: "-1" }
            - { name: SWARMTRACK_DETECTOR_BUS__LEASE_MS, value: "1000" }
            - { name: SWARMTRACK_DETECTOR_BUS__KEEP_ALIVE, value: "4" }
            - { name: SWARMTRACK_DETECTOR_BUS__RETRY, value: '{"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}' }
            - { name: SWARMTRACK_WATCHDOG_S, value: "30" }   # a wedged loop exits; the kubelet restarts it
          # The work loop touches /tmp/heartbeat (SWARMTRACK_HEARTBEAT_FILE in the image).
          livenessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "15"] }
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            exec: { command: [python, -m, swarmtrack_shared.healthcheck, /tmp/heartbeat, "5"] }
            periodSeconds: 5
          resources:
            requests: { cpu: 1000m, memory: 512Mi }
            limits: { memory: 2Gi }
